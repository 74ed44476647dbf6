"""The experiments' check that the top-level package ``envs`` is mlmdp-marl's (issue 16).

An unrelated PyPI package is also called ``envs``; installed after mlmdp-marl it overwrites
or shadows ours, and every experiment would then fail later with an unclear error (an
unknown ``rooms_foraging_v0``, or PettingZoo's ``NamespaceNotFound``). Our ``envs`` sets
``__mlmdp_marl__ = True``; :func:`require_envs` runs when :mod:`mlmdp_marl.experiments` is
imported. The core :mod:`mlmdp_marl` never imports ``envs``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

ENVS_FIX = (
    "the unrelated PyPI package 'envs' has the same name and replaced or shadows it. "
    "Fix: pip uninstall envs, then reinstall mlmdp-marl (from its source tree: "
    "pip install --force-reinstall --no-deps .)"
)


def require_envs() -> ModuleType:
    """The imported top-level ``envs`` if it is mlmdp-marl's, else ImportError naming the fix."""
    try:
        envs = importlib.import_module("envs")
    except ModuleNotFoundError as error:
        if error.name != "envs":
            raise  # a missing dependency of ours names itself
        raise ImportError(
            f"mlmdp-marl's top-level package 'envs' is not installed: {ENVS_FIX}"
        ) from error
    if getattr(envs, "__mlmdp_marl__", None) is not True:
        where = getattr(envs, "__file__", None) or list(getattr(envs, "__path__", []))
        raise ImportError(f"the top-level package 'envs' ({where}) is not mlmdp-marl's: {ENVS_FIX}")
    return envs
