"""Docs that cannot drift: every command and Python example in README.md and docs/*.md runs.

Each document's fenced blocks are run in order, in a temporary directory that stands in for the
repository root and for ``$HOME`` (caches and outputs land there, never in the checkout):

- ``python`` blocks run in one interpreter per document, cumulatively (a later block may use what
  an earlier one defined), with sizes shrunk by :data:`SHRINK` (episodes of a fraction of a
  second, grids of a few points, a run or two);
- each command of a ``bash`` block runs as written, with the same sizes shrunk and tiny-map
  overrides added; a command that needs what this machine lacks (a SLURM cluster) is composed
  with Hydra's ``--cfg hydra`` instead of launched, so every override is still checked;
- blocks fenced as ``text`` (outputs, layouts, signatures) are not run.

A block or command that cannot run here is listed in :data:`NOT_RUN` with the reason, and the
test fails if such an entry no longer matches anything (so the list cannot go stale either).
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from dogbo.diagnose import pipeline

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]

# name=value settings shrunk wherever they appear (keyword arguments and Hydra overrides)
SHRINK = {
    "duration_s": "0.3",
    "episode_s": "0.3",
    "hardware_episode_s": "0.3",
    "map.episode_s": "0.3",
    "elites.episode_s": "1.5",
    "grid_size": "8",
    "map.grid_size": "8",
    "runs": "1",
    "trials": "3",
    "evaluations": "40",
    "init": "20",
    "batch_size": "20",
    "elites.evaluations": "40",
    "elites.init": "20",
    "elites.batch_size": "20",
}
# overrides added to every command of an app (a tiny cached map instead of the shipped one)
ADDED = {
    "dogbo-run": [
        "map.grid_size=8",
        "map.episode_s=0.3",
        "hardware_episode_s=0.3",
        "runs=1",
        "trials=3",
        "nthread=1",
        "elites.evaluations=40",
        "elites.init=20",
        "elites.batch_size=20",
        "elites.episode_s=1.5",
    ],  # a behaviour needs two complete steps
    "dogbo-map": ["grid_size=8", "episode_s=0.3", "nthread=1", "workers=1", "progress=false"],
    "dogbo-elites": ["evaluations=40", "init=20", "batch_size=20", "episode_s=1.5", "nthread=1"],
    "dogbo-sim": ["duration_s=0.3"],
}
# options added to a script's command (its sample sizes)
SCRIPT_ADDED = {"scripts/ite_study.py": ["--elites", "4", "--nthread", "1"]}
# where a command needs what no test machine has, one job of it is composed, not launched
COMPOSE_ONLY = ("hydra/launcher=submitit_slurm",)
# (document, text the block or command starts with): why it is not run here
NOT_RUN = {
    ("README.md", "bash scripts/main.sh"): "the main job itself (10 min); its smoke is tests/apps",
    ("README.md", "bash scripts/test.sh"): "this test suite",
    ("diagnosis.md", "dogbo diagnose --model SIM.xml"): "a synopsis with placeholders; the CLI is run "
    "end to end in tests/diagnose",
}
TIMEOUT_S = 600


def blocks(doc: Path) -> list[tuple[str, str, int]]:
    """``(language, text, first line)`` of every fenced block of a Markdown file."""
    out, lang, start, buf = [], None, 0, []
    for i, line in enumerate(doc.read_text().splitlines(), 1):
        m = re.match(r"^\s*```(\S*)\s*$", line)
        if m and lang is None:
            lang, start, buf = m.group(1) or "text", i + 1, []
        elif m:
            out.append((lang, "\n".join(buf), start))
            lang = None
        elif lang is not None:
            buf.append(line)
    assert lang is None, f"{doc.name}: unclosed code block from line {start}"
    return out


def commands(text: str) -> list[str]:
    """The shell commands of a bash block: continuations joined, comments dropped."""
    joined = re.sub(r"\s*\\\n\s*", " ", text)
    out = []
    for line in joined.splitlines():
        line = re.sub(r"(^|\s)#.*$", "", line).strip()
        if line:
            out.append(line)
    return out


def shrink(text: str) -> str:
    """``text`` with every :data:`SHRINK` setting (``k=v`` or ``k = v``) set to its small value."""
    for key, small in SHRINK.items():
        text = re.sub(rf"(?<![\w.]){re.escape(key)}(\s*=\s*)[\w.\-+]+", rf"{key}\g<1>{small}", text)
    return text


def not_run(doc: Path, text: str) -> str | None:
    for (name, start), why in NOT_RUN.items():
        if doc.name == name and text.strip().startswith(start):
            return why
    return None


def environment(tmp: Path) -> dict[str, str]:
    env = {
        **os.environ,
        "HOME": str(tmp),
        "DOGBO_CACHE": str(tmp / "cache"),
        "MPLBACKEND": "Agg",
        "PYTHONPATH": str(REPO),
    }
    return env


def run_command(cmd: str, tmp: Path) -> subprocess.CompletedProcess:
    words = shlex.split(shrink(cmd))
    app = words[0]
    if app in ADDED:
        flags = [w for w in words[1:] if w.startswith("-")]
        given = {w.split("=", 1)[0] for w in words[1:] if "=" in w}
        added = [a for a in ADDED[app] if a.split("=", 1)[0] not in given]
        if app == "dogbo-run" and not any(w.startswith("map.source=") for w in words):
            added.append("map.source=cache")  # a tiny map of its own, not the 20,000-point shipped one
        if app == "dogbo-run" and not any(w.startswith("elites.source=") for w in words):
            added.append("elites.source=cache")
        rest = [w for w in words[1:] if not w.startswith("-")]
        if any(c in words for c in COMPOSE_ONLY):
            # compose one job of the sweep (its first value of each list) with the launcher's config
            flags = [f for f in flags if f not in ("-m", "--multirun")] + ["--cfg=hydra"]
            rest = [w.split(",")[0] if "=" in w else w for w in rest]
        words = [app, *flags, *rest, *added]
    elif app == "python" and len(words) > 1 and words[1].startswith("scripts/"):
        words = [sys.executable, str(REPO / words[1]), *words[2:], *SCRIPT_ADDED.get(words[1], [])]
    return subprocess.run(words, cwd=tmp, env=environment(tmp), capture_output=True, text=True, timeout=TIMEOUT_S)


def snapshot() -> dict[str, int]:
    """Modification times of the checkout's data: a doc's command must never write there."""
    return {
        str(p): p.stat().st_mtime_ns
        for top in ("assets", "docs/results", "results", "outputs")
        for p in (REPO / top).rglob("*")
        if p.is_file()
    }


def doc_id(doc: Path) -> str:
    return doc.relative_to(REPO).as_posix()


@pytest.mark.parametrize("doc", DOCS, ids=doc_id)
def test_every_command_and_example_of_the_doc_runs(doc, tmp_path):
    # relative paths as from the repository root; outputs (export=assets/maps, results_dir=docs/...)
    # land in the temporary tree, never in the checkout
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "examples").symlink_to(REPO / "docs" / "examples")
    python: list[str] = []
    before = snapshot()
    for lang, text, line in blocks(doc):
        where = f"{doc_id(doc)}:{line}"
        if lang == "python":
            if not not_run(doc, text):
                python.append(f"# --- {where}\n{shrink(text)}\n")
        elif lang in ("bash", "sh", "shell", "console"):
            for cmd in commands(text):
                if not_run(doc, cmd):
                    continue
                res = run_command(cmd, tmp_path)
                assert res.returncode == 0, f"{where}: `{cmd}` failed:\n{res.stdout[-1500:]}\n{res.stderr[-3000:]}"
    if python:
        res = subprocess.run(
            [sys.executable, "-c", "\n".join(python)],
            cwd=tmp_path,
            env=environment(tmp_path),
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
        )
        assert res.returncode == 0, f"{doc_id(doc)}: its Python examples failed:\n{res.stderr[-3000:]}"
    assert snapshot() == before, f"{doc_id(doc)}: its commands wrote into the checkout"


def test_every_not_run_entry_still_names_something():
    texts = {d.name: [t for _, b, _ in blocks(d) for t in [b, *commands(b)]] for d in DOCS}
    stale = [key for key in NOT_RUN if not any(t.strip().startswith(key[1]) for t in texts.get(key[0], []))]
    assert not stale, f"NOT_RUN entries that match no block any more: {stale}"


def test_shrink_and_commands():
    assert shrink("simulate(x, duration_s=30.0, seeds=range(3))") == "simulate(x, duration_s=0.3, seeds=range(3))"
    assert shrink("dogbo-run runs=50 trials=20 map.grid_size=200") == "dogbo-run runs=1 trials=3 map.grid_size=8"
    assert (
        shrink("EliteSpec('5d', 'no_boom', evaluations=2000, init=500)")
        == "EliteSpec('5d', 'no_boom', evaluations=40, init=20)"
    )
    assert commands("dogbo-run a=1 \\\n    b=2   # note\n# only a comment\nls") == ["dogbo-run a=1 b=2", "ls"]


def test_the_diagnosis_docs_state_the_codes_thresholds():
    text = (REPO / "docs" / "diagnosis.md").read_text()
    pooled = f"z > {pipeline.LOC_Z:g} and excess > {pipeline.LOC_EXCESS_ALL:g}"
    phase = f"z > {pipeline.LOC_Z:g},\n   excess > {pipeline.LOC_EXCESS_PHASE:g}"
    assert pooled in text and phase in text, "docs/diagnosis.md's significance rule differs from the code's"
