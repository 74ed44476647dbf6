"""A top-level ``envs`` that is not ours (the PyPI package of that name) is a clear ImportError.

Each case runs a fresh interpreter in which the only ``envs`` is a fake one: the foreign
package alone (it shadows ours), the foreign ``__init__`` over our submodules (it overwrote
ours), and our submodules without any ``__init__`` (what uninstalling the foreign package
leaves). The core ``mlmdp_marl`` never imports ``envs`` and is not affected.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import envs

FIX = "pip uninstall envs, then reinstall mlmdp-marl"
OURS = Path(envs.__file__).parent


# Run first in the child: the top-level "envs" is found only in the fake's folder, as if it
# were the only one installed. (A folder without __init__.py first on PYTHONPATH would not do:
# a namespace portion never shadows a regular package installed further down the path.)
ONLY_THE_FAKE = """
import importlib.machinery, sys
class _OnlyTheFake:
    def find_spec(self, name, path=None, target=None):
        if name == "envs":
            return importlib.machinery.PathFinder.find_spec(name, [{folder!r}])
        return None
sys.meta_path.insert(0, _OnlyTheFake())
"""


def run(code: str, path: Path | None) -> subprocess.CompletedProcess[str]:
    environment = dict(os.environ)
    if path is not None:
        environment["PYTHONPATH"] = os.pathsep.join(
            [str(path), *filter(None, [environment.get("PYTHONPATH")])]
        )
        code = ONLY_THE_FAKE.format(folder=str(path)) + code
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=environment,
        cwd=path or OURS.parent,
        timeout=120,
        check=False,
    )


def fake_envs(root: Path, *, ours: bool, foreign_init: bool) -> Path:
    package = root / "envs"
    package.mkdir()
    if ours:
        for source in OURS.glob("*.py"):
            shutil.copy(source, package / source.name)
        (package / "__init__.py").unlink()
    if foreign_init:
        (package / "__init__.py").write_text('"""Not mlmdp-marl."""\nVERSION = "0.0.1"\n')
    return root


# Prints whether the core imported envs, then tries the experiment layer.
CORE_THEN_EXPERIMENTS = """
import sys
import mlmdp_marl
print("core imports envs:", "envs" in sys.modules)
import mlmdp_marl.experiments
"""


@pytest.mark.parametrize(
    ("ours", "foreign_init"),
    [(False, True), (True, True), (True, False)],
    ids=["shadowed", "overwritten", "init removed"],
)
def test_the_experiment_layer_refuses_an_envs_that_is_not_ours(tmp_path, ours, foreign_init):
    path = fake_envs(tmp_path, ours=ours, foreign_init=foreign_init)
    result = run(CORE_THEN_EXPERIMENTS, path)
    assert result.returncode == 1
    assert "core imports envs: False" in result.stdout
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError: the top-level package 'envs' (")
    assert str(tmp_path / "envs") in last and "is not mlmdp-marl's" in last and FIX in last


@pytest.mark.parametrize("foreign_init", [True, False], ids=["overwritten", "init removed"])
def test_our_env_modules_refuse_to_load_under_an_envs_that_is_not_ours(tmp_path, foreign_init):
    path = fake_envs(tmp_path, ours=True, foreign_init=foreign_init)
    result = run("from envs import rooms_foraging_v0", path)
    assert result.returncode == 1
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError: the top-level package 'envs' (") and FIX in last


def test_our_envs_carries_the_marker_and_the_experiment_layer_accepts_it():
    assert envs.__mlmdp_marl__ is True
    result = run(CORE_THEN_EXPERIMENTS + "print('experiments imported')", None)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split("\n")[:2] == ["core imports envs: False", "experiments imported"]


@pytest.mark.parametrize("foreign_init", [True, False], ids=["overwritten", "init removed"])
def test_the_command_says_so_in_one_line_and_exits_2(tmp_path, foreign_init):
    path = fake_envs(tmp_path, ours=True, foreign_init=foreign_init)
    result = run(
        "import sys\nfrom mlmdp_marl.console import main\nsys.exit(main(['--help']))", path
    )
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mlmdp-marl: error: the top-level package")
    assert FIX in lines[0]
