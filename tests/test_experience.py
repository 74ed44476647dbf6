"""The transition record: an immutable named tuple with plain fields (docs/DECISIONS.md)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from mlmdp_marl.agents.hierarchical import HierarchicalForager
from mlmdp_marl.experience import Experience


def test_fields_defaults_and_unpacking() -> None:
    record = Experience(3, 4)
    assert (record.state, record.state_next, record.reward) == (3, 4, 0.0)
    state, state_next, reward = Experience(5, 6, -1.0)
    assert (state, state_next, reward) == (5, 6, -1.0)


def test_immutable() -> None:
    record = Experience(1, 2, 0.5)
    with pytest.raises(AttributeError):
        record.state = 7  # type: ignore[misc]
    assert record == Experience(1, 2, 0.5)


def test_pickles() -> None:
    record = Experience(1, 2, 0.5)
    copy = pickle.loads(pickle.dumps(record))
    assert copy == record and type(copy) is Experience


def test_observe_returns_an_experience_of_plain_numbers() -> None:
    forager = HierarchicalForager("forager_0", 10, rng=0)
    record = forager.observe(np.int64(2), 1, 1.0, np.int64(3))
    assert type(record) is Experience
    assert record == Experience(2, 3, 1.0)
    assert [type(value) for value in record] == [int, int, float]
