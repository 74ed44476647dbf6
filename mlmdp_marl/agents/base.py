"""The forager contract: two methods, as small as bsuite's ``Agent``.

A forager is driven by a loop (``mlmdp_marl.experiments.loop.step_loop``):

    action = forager.act(observation, view)
    ... env.step ...
    experience = forager.observe(observation, action, reward, observation_next, view)

``view`` is the read-only shared task-library view (``TaskLibraryView``); the baselines here
ignore it and accept ``None``. ``observe`` returns the experience the agent wants recorded in the
shared library, or ``None`` (every baseline returns ``None``). Each forager owns one
``np.random.Generator``, passed in at construction, so one seed gives one run, bit for bit.

This module also holds the small checks the baselines share; they raise ``ValueError`` or
``TypeError`` naming the argument, what was expected and what came.
"""

from __future__ import annotations

import numbers
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Forager",
    "as_generator",
    "check_action",
    "check_agent_id",
    "check_state",
    "positive_int",
]

# Exact types accepted without further checks on the hot path (the env's "index" observation
# is np.int64).
_FAST_INT_TYPES = frozenset({int, np.int64, np.int32, np.intp})


@runtime_checkable
class Forager(Protocol):
    """What a training loop needs from a forager (bsuite-sized: two methods).

    Observations are state indices (``observation="index"`` in :mod:`envs`); actions are
    ints in ``0 .. 4`` (0 stay, 1 up, 2 down, 3 left, 4 right).
    """

    agent_id: str

    def act(self, observation: Any, view: Any = None) -> int:
        """The action to take in ``observation`` (may draw from the forager's generator)."""
        ...

    def observe(
        self,
        observation: Any,
        action: int,
        reward: float,
        observation_next: Any,
        view: Any = None,
    ) -> Any | None:
        """Learn from one transition; return experience for the shared library, or None."""
        ...


def as_generator(rng: object, name: str = "rng") -> np.random.Generator:
    """``rng`` as a Generator: a Generator is used as is, an int seeds a new one.

    ``None`` makes one from fresh entropy (not reproducible; pass a seed for reproducible runs).
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        return np.random.default_rng()
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, (bool, np.bool_)):
        if rng < 0:
            raise ValueError(f"{name} must be a np.random.Generator or a seed >= 0; got {rng}")
        return np.random.default_rng(int(rng))
    raise TypeError(
        f"{name} must be a np.random.Generator, an int seed or None; got {type(rng).__name__}"
    )


def check_agent_id(agent_id: object) -> str:
    """``agent_id`` if it is a non-empty str, else TypeError/ValueError."""
    if not isinstance(agent_id, str):
        raise TypeError(
            f"agent_id must be a str such as 'forager_0'; got {type(agent_id).__name__}"
        )
    if not agent_id:
        raise ValueError("agent_id must be a non-empty str such as 'forager_0'; got ''")
    return agent_id


def check_state(value: object, name: str, n_states: int, owner: str = "") -> int:
    """``value`` as an int state index in ``0 .. n_states - 1``: the one check of a state.

    Accepts Python and numpy integers and 0-d integer arrays (the env's ``"index"``
    observation); a bool, float, coordinates or a one-hot vector is a TypeError, an index out
    of range a ValueError, each naming ``name`` (and ``owner``, the agent, when given).
    """
    kind = type(value)
    if kind in _FAST_INT_TYPES and 0 <= value < n_states:
        return int(value)
    if kind is np.ndarray and value.shape == () and value.dtype.kind in "iu":
        value = int(value)
    elif isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        shape = f" of shape {value.shape}" if isinstance(value, np.ndarray) else ""
        raise TypeError(
            f"{name} must be a state index (an int in 0 .. {n_states - 1}, the env's "
            f'observation="index"); got {kind.__name__}{shape}: {value!r}'
            + (f" for {owner}" if owner else "")
        )
    if 0 <= value < n_states:
        return int(value)
    raise ValueError(
        f"{name} must be a state index in 0 .. {n_states - 1}; got {value!r}"
        + (f" for {owner}" if owner else "")
    )


def check_action(action: object, n_actions: int) -> int:
    """``action`` as an int in ``0 .. n_actions - 1``, else ValueError."""
    if type(action) is int and 0 <= action < n_actions:
        return action
    if isinstance(action, np.integer) and 0 <= action < n_actions:
        return int(action)
    raise ValueError(f"action must be an int in 0 .. {n_actions - 1}; got {action!r}")


def positive_int(name: str, value: object) -> int:
    """``value`` as an int >= 1, else TypeError/ValueError naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be a positive int; got {type(value).__name__}")
    if value < 1:
        raise ValueError(f"{name} must be a positive int; got {value}")
    return int(value)
