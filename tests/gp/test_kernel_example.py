"""docs/kernels.md quotes the output of docs/examples/kernel_example.py: the quote is what it prints.

The quoted block sits between :data:`BEGIN` and :data:`END` in the doc (a ``text`` fence whose
``$ python ...`` line is the command, the rest the output), so it cannot drift from the example.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "kernels.md"
EXAMPLE = REPO / "docs" / "examples" / "kernel_example.py"
BEGIN = "<!-- kernel_example output: begin (checked by tests/gp/test_kernel_example.py) -->"
END = "<!-- kernel_example output: end -->"


def quoted_output() -> list[str]:
    """The output lines docs/kernels.md quotes (without the fence and the ``$`` command line)."""
    text = DOC.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1, f"{DOC.name} needs one marked output block"
    block = text.split(BEGIN, 1)[1].split(END, 1)[0].strip().splitlines()
    assert block[0].startswith("```") and block[-1] == "```", "the marked block is one fenced block"
    return [line.rstrip() for line in block[1:-1] if not line.startswith("$ ")]


def test_the_doc_quotes_what_the_example_prints():
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    res = subprocess.run(
        [sys.executable, str(EXAMPLE)], cwd=REPO, env=env, capture_output=True, text=True, timeout=300
    )  # ~9 s of CPU; the timeout only guards a hang on a busy machine
    assert res.returncode == 0, res.stderr[-3000:]
    printed = [line.rstrip() for line in res.stdout.strip().splitlines()]
    assert printed == quoted_output(), "docs/kernels.md quotes another output:\n" + res.stdout
