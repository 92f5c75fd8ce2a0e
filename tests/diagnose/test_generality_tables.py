"""docs/diagnosis.md's generality and calibration tables are the ones the stored rows give."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_the_docs_tables_are_recomputed_from_the_rows():
    script = REPO / "scripts" / "diagnosis_tables.py"
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, check=True).stdout
    doc = (REPO / "docs" / "diagnosis.md").read_text()
    begin, end = "<!-- generality-tables: begin -->", "<!-- generality-tables: end -->"
    assert begin in doc and end in doc
    block = doc[doc.index(begin) : doc.index(end) + len(end)]
    assert block == out.strip(), "docs/diagnosis.md's tables differ: run python scripts/diagnosis_tables.py --write"
