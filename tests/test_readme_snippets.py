"""The python snippets of README.md and docs/ run as written (each in a fresh interpreter)."""
from __future__ import annotations

import glob
import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# (file, section heading) of every quick snippet; each section's first python block runs.
SNIPPETS = (
    ("README.md", "## A gradient through a few steps"),
    ("README.md", "## Materials as values"),
    ("README.md", "## Reinforcement learning"),
    ("docs/guide.md", "## Simulator"),
    ("docs/materials.md", "## Example: a sand column beside a tank of water"),
    ("docs/colliders.md", "## Example: a block falling onto a ball on an incline"),
    ("docs/colliders.md", "## Free rigid bodies"),
    ("docs/colliders.md", "### Free bodies in a simulator"),
)
# Snippets that take tens of seconds run elsewhere: benchmarks/readme_snippet.py runs and times this one.
ELSEWHERE = (("README.md", "## Robots, simulators, training"),)
_BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def _read(path: str) -> str:
    with open(os.path.join(ROOT, path)) as f:
        return f.read()


def _section(text: str, heading: str) -> str:
    start = text.index(heading + "\n")
    end = text.find("\n## ", start + len(heading))
    return text[start:end if end >= 0 else None]


def _snippet(path: str, heading: str) -> str:
    blocks = _BLOCK.findall(_section(_read(path), heading))
    assert blocks, f"no python snippet under {heading!r} in {path}"
    return blocks[0]


@pytest.mark.parametrize("path,heading", SNIPPETS, ids=[f"{p}:{h.lstrip('# ')}" for p, h in SNIPPETS])
def test_snippet_runs(path, heading):
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", _snippet(path, heading)], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip(), "the snippet prints its result"


def test_every_python_snippet_is_run_somewhere():
    # A snippet added to README.md or docs/ without an entry above would never be checked.
    covered = {_snippet(p, h) for p, h in SNIPPETS + ELSEWHERE}
    files = ["README.md"] + sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, "docs", "*.md")))
    missed = [(f, block.splitlines()[0]) for f in files for block in _BLOCK.findall(_read(f)) if block not in covered]
    assert not missed, f"python snippets no test runs (add them to SNIPPETS): {missed}"
