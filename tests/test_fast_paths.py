"""The per-step fast paths give what the general code gives (bit for bit).

* ``SharedTaskLibrary.record`` checks a plain ``Experience`` with int states and a float reward
  by type; anything else (numpy ints, int rewards, subclasses) takes the general checks and is
  stored the same way.
* ``SharedTaskLibrary.commit`` counts a transition between seen states without ``_apply``'s
  new-state checks; the result is ``_apply``'s.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from library_fixtures import (
    SMALL_CONFIG,
    assert_snapshots_equal,
    feed,
    random_walk_stream,
    snapshot,
)

from mlmdp_marl.experience import Experience
from shared_library import SharedTaskLibrary

AGENTS = ["forager_0", "forager_1", "forager_2"]


@pytest.fixture(scope="module")
def stream(tables):
    passive, _, agents = tables
    return random_walk_stream(passive, agents, 0, 120, seed=5)


def new_library(tables, config=SMALL_CONFIG):
    passive, moves, _ = tables
    return SharedTaskLibrary(passive, moves, config, agents=list(AGENTS))


class _Subclassed(Experience):
    __slots__ = ()


VARIANTS = {
    "numpy ints": lambda e: Experience(np.int64(e.state), np.int32(e.state_next), e.reward),
    "int reward": lambda e: Experience(e.state, e.state_next, int(e.reward)),
    "numpy reward": lambda e: Experience(e.state, e.state_next, np.float64(e.reward)),
    "subclass": lambda e: _Subclassed(e.state, e.state_next, e.reward),
}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_records_off_the_fast_path_are_stored_alike(tables, stream, variant) -> None:
    plain, other = new_library(tables), new_library(tables)
    feed(plain, stream)
    convert = VARIANTS[variant]
    feed(other, [[(agent, convert(e)) for agent, e in step] for step in stream])
    assert_snapshots_equal(snapshot(plain), snapshot(other), variant)


def test_fast_record_queues_the_object_itself(tables) -> None:
    library = new_library(tables)
    experience = Experience(0, 1, 0.0)
    library.record("forager_1", experience)
    library.record("forager_1", experience)
    assert library._pending == {"forager_1": [experience, experience]}
    assert library._pending["forager_1"][0] is experience


@pytest.mark.parametrize(
    ("experience", "word"),
    [
        (Experience(0, 39, 0.0), "state_next"),
        (Experience(39, 0, 0.0), r"experience\.state "),
        (Experience(0, -1, 0.0), "state_next"),
        (Experience(0, 1, float("-inf")), "reward"),
    ],
)
def test_fast_record_rejects_what_the_checks_reject(tables, experience, word) -> None:
    library = new_library(tables)
    with pytest.raises(ValueError, match=word):
        library.record("forager_0", experience)
    assert library._pending == {}


@pytest.mark.parametrize("buffer_size", [None, 40])
def test_commit_of_seen_transitions_is_apply(tables, stream, buffer_size) -> None:
    """Steps whose states are all seen: commit = _apply one by one (sorted foragers) + an empty
    commit, on a twin fed the same records."""
    config = dataclasses.replace(SMALL_CONFIG, buffer_size=buffer_size)
    library, twin = new_library(tables, config), new_library(tables, config)
    feed(library, stream[:60])
    feed(twin, stream[:60])
    checked = 0
    for step in stream[60:]:
        library.view()
        twin.view()
        if not all(library._is_seen[e.state] and library._is_seen[e.state_next] for _, e in step):
            feed(library, [step])
            feed(twin, [step])
            continue
        for agent, experience in step:
            library.record(agent, experience)
        library.commit()
        for agent, experience in sorted(step, key=lambda item: item[0]):
            seen = twin.n_seen
            twin._apply(agent, experience)
            assert twin.n_seen == seen  # nothing new to the map
        twin.commit()
        assert_snapshots_equal(snapshot(twin), snapshot(library), f"step {checked}")
        assert twin._users == library._users and twin.version == library.version
        assert list(twin._buffer or ()) == list(library._buffer or ())
        checked += 1
    assert checked > 20
