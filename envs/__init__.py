"""PettingZoo parallel environments for LMDP foraging: a corridor and rooms of foragers.

Importing this package registers, for both ``"parallel"`` and ``"aec"``:

* ``mlmdp/corridor-v0`` -> :mod:`envs.corridor_v0`
* ``mlmdp/rooms_foraging-v0`` -> :mod:`envs.rooms_foraging_v0`
* ``mlmdp/grid_foraging-v0`` -> :mod:`envs.grid_foraging_v0`

so ``import envs; pettingzoo.make("parallel", "mlmdp/rooms_foraging-v0", n_agents=4)`` works.
Each spec's ``max_cycles`` and ``kwargs`` are the environment's own defaults
(``pettingzoo.spec("parallel", "mlmdp/rooms_foraging-v0").max_cycles == 50_000``), and a
made environment names its id and version in ``metadata`` (``"id"``, ``"version"``, and
PettingZoo's ``"name"``, e.g. ``"rooms_foraging_v0"``) and in ``env.unwrapped.spec``.

``__mlmdp_marl__ = True`` marks this package as mlmdp-marl's: an unrelated PyPI package is
also called ``envs`` (see :mod:`envs._identity`).
"""

from __future__ import annotations

# Set before any submodule is imported: each checks it (envs._identity).
__mlmdp_marl__ = True

from importlib.metadata import PackageNotFoundError as _NoDistribution
from importlib.metadata import version as _distribution_version

import pettingzoo

from envs import corridor_v0, grid_foraging_v0, rooms_foraging_v0
from envs._grid_env import argument_defaults
from envs.layout import GridLayout

try:  # one source: the installed distribution's metadata (pyproject.toml)
    __version__ = _distribution_version("mlmdp-marl")
except _NoDistribution:  # a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["GridLayout", "corridor_v0", "grid_foraging_v0", "rooms_foraging_v0"]

_MODULES = (corridor_v0, rooms_foraging_v0, grid_foraging_v0)
# id -> module name; the ids are the classes' metadata["id"]
ENVIRONMENTS = {module.parallel_env.metadata["id"]: module.__name__ for module in _MODULES}


def _register() -> None:
    """Register every environment once (a re-import does not warn about overriding).

    ``max_cycles`` and ``kwargs`` are the defaults of the environment's signature.
    """
    entry_points = {"parallel": "parallel_env", "aec": "env"}
    registries = {"parallel": pettingzoo.parallel_registry, "aec": pettingzoo.aec_registry}
    for module in _MODULES:
        env_id = module.parallel_env.metadata["id"]
        kwargs = argument_defaults(module.parallel_env)
        max_cycles = kwargs.pop("max_cycles")
        for env_type, factory in entry_points.items():
            if env_id not in registries[env_type]:
                pettingzoo.register(
                    env_type,
                    env_id,
                    entry_point=f"{module.__name__}:{factory}",
                    max_cycles=max_cycles,
                    kwargs=kwargs,
                )


_register()
