"""Fixtures shared by the library tests."""

from __future__ import annotations

import pytest
from library_fixtures import env_tables, rooms_env


@pytest.fixture(scope="module")
def tables():
    """(passive dynamics, move table, agents) of the 3-forager rooms env, once per module."""
    return env_tables(rooms_env(n_agents=3))
