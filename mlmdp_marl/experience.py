"""The record a forager returns from ``observe`` and a library stores: one physical transition."""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["Experience"]


class Experience(NamedTuple):
    """One physical transition of one forager: ``state -> state_next`` with its reward.

    An immutable record, a named tuple as ``dm_env.TimeStep`` is: it is made once per forager
    and step, and a tuple is built in C, where a frozen dataclass sets each field through
    ``object.__setattr__`` (about half the cost per record).
    """

    state: int
    state_next: int
    reward: float = 0.0
