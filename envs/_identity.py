"""Refuse to run under a top-level ``envs`` package that is not mlmdp-marl's.

The unrelated PyPI package ``envs`` has the same top-level name. Installed after mlmdp-marl
it overwrites ``envs/__init__.py`` (our submodules stay, so ``from envs import
rooms_foraging_v0`` would import but nothing is registered) and uninstalling it then removes
that file. Our ``envs/__init__.py`` sets the marker ``__mlmdp_marl__ = True`` before it
imports any submodule, and every environment module imports this one, so a foreign or
missing ``__init__`` is an ImportError naming the fix instead of a ``NamespaceNotFound``
later. (When the foreign package shadows ours instead, none of our files is imported:
``mlmdp_marl.experiments`` makes the same check on import.)
"""

from __future__ import annotations

import sys

FIX = (
    "the unrelated PyPI package 'envs' has the same name and replaced or shadows it. "
    "Fix: pip uninstall envs, then reinstall mlmdp-marl (from its source tree: "
    "pip install --force-reinstall --no-deps .)"
)


def check_package() -> None:
    """ImportError unless the imported top-level ``envs`` carries mlmdp-marl's marker."""
    package = sys.modules.get(__name__.rpartition(".")[0])
    if getattr(package, "__mlmdp_marl__", None) is not True:
        where = getattr(package, "__file__", None) or list(getattr(package, "__path__", []))
        raise ImportError(f"the top-level package 'envs' ({where}) is not mlmdp-marl's: {FIX}")


check_package()
