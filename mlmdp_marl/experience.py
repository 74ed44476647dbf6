"""The record a forager returns from ``observe`` and a library stores: one physical transition."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Experience"]


@dataclass(frozen=True)
class Experience:
    """One physical transition of one forager: ``state -> state_next`` with its reward."""

    state: int
    state_next: int
    reward: float = 0.0
