"""The scripts in examples/ run to the end, and the README's snippets are among them verbatim.

"Verbatim" is checked on the code: comments and blank lines may differ, every statement must be
the README's, in its order.

Each script runs in its own interpreter (a subprocess) from an empty working folder, so the
files it writes (``subtasks.png``, ``library.bin``) land there; the package is imported from
this checkout, as the rest of the suite imports it.
"""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import tokenize
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
EXAMPLES = REPOSITORY / "examples"
SCRIPTS = sorted(EXAMPLES.glob("*.py"))
NEEDS_MATPLOTLIB = {"readme_offline_hierarchy.py"}
WRITES = {"readme_offline_hierarchy.py": "subtasks.png", "readme_shared_library.py": "library.bin"}
TIMEOUT_S = 300  # each script takes seconds; the margin is for a loaded machine


def readme_snippets() -> list[str]:
    """The Python code blocks of README.md, in order."""
    text = (REPOSITORY / "README.md").read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)


def code_only(source: str) -> str:
    """``source`` without its comments, trailing spaces and blank lines."""
    lines = source.splitlines()
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            row, col = token.start
            lines[row - 1] = lines[row - 1][:col]
    return "\n".join(line.rstrip() for line in lines if line.strip()) + "\n"


def test_examples_exist():
    assert len(SCRIPTS) >= 8, [script.name for script in SCRIPTS]


def test_every_readme_snippet_is_an_example_verbatim():
    copies = {script.name: code_only(script.read_text(encoding="utf-8")) for script in SCRIPTS}
    readme_copies = {name: text for name, text in copies.items() if name.startswith("readme_")}
    snippets = [code_only(snippet) for snippet in readme_snippets()]
    assert snippets, "README.md has no Python snippets"
    for snippet in snippets:
        holders = [name for name, text in readme_copies.items() if snippet in text]
        assert holders, f"no examples/readme_*.py holds this README snippet verbatim:\n{snippet}"
    for name, text in readme_copies.items():  # and no copy holds a snippet the README dropped
        assert any(snippet in text for snippet in snippets), f"{name} is in no README snippet"


@pytest.mark.parametrize("script", SCRIPTS, ids=[script.name for script in SCRIPTS])
def test_example_runs(script: Path, tmp_path: Path):
    if script.name in NEEDS_MATPLOTLIB:
        pytest.importorskip("matplotlib")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        part for part in (str(REPOSITORY), env.get("PYTHONPATH", "")) if part
    )
    env.setdefault("MPLBACKEND", "Agg")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    completed = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    assert completed.returncode == 0, (
        f"{script.name} exited with {completed.returncode}\n"
        f"stdout:\n{completed.stdout}\nstderr:\n{completed.stderr}"
    )
    if script.name in WRITES:
        assert (tmp_path / WRITES[script.name]).stat().st_size > 0
