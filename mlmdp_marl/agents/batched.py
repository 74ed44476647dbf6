"""Recompose, in one batch, the tasks of hierarchical foragers that read one library view.

Foragers sharing a library see one view, so they recompose their tasks at the same steps: all
of them when the model changes, and every ``higher_interval`` own steps after that (a forager
that joined later keeps its own phase). Each recomposition is the forager's own (its counts
give its copy weights), but the costly part, z = Z w + s z_frontier with the shared dense
basis Z of shape (n, n), can be one product for the K foragers due at a step::

    W  (K, n)   the foragers' copy weights after _in_range, one row each
    Zw = W @ Z.T  (K, n)   one GEMM instead of K GEMVs (Z is read once, not K times)

:class:`SharedRecomposition` does that before the foragers act: ``prepare(view, states)``
recomposes every due forager of its group, so their ``act`` finds the task fresh and does not
recompose it again. A batch of one is left to the forager itself, so one forager (and every
forager with its own library) runs exactly the code it runs without this module.

Floating point. ``exact=True`` recomposes each forager with its own GEMVs, bit-identical to
the unbatched run. ``exact=False`` (the default) uses the GEMM, and z at the forager's own
state (all that :func:`~mlmdp_marl.agents.hierarchical._in_range` reads of its first solve)
is one row dot instead of a full product: z changes in its last bits (BLAS sums in another
order), so a shared run's trajectories can move away from the unbatched run's. The batch is
formed in sorted ``agent_id`` order, so a run is still a function of its seed alone, whatever
the order of the foragers' dict. The row-wise arithmetic is in
:mod:`mlmdp_marl.agents.batched_rows`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mlmdp_marl.agents.batched_rows import ViewTables, recompose_batch
from mlmdp_marl.agents.hierarchical import HierarchicalForager

__all__ = ["SharedRecomposition", "shared_groups"]


class SharedRecomposition:
    """The foragers of one library whose due recompositions are done in one batch.

    Args:
        foragers: agent_id -> :class:`HierarchicalForager`, all reading the same library.
        join_at: agent_id -> step before which (inclusive) the forager does not act (default 0).
        exact: recompose with per-forager GEMVs (bit-identical to the unbatched run) instead of
            one GEMM for the batch.

    Raises:
        ValueError: ``foragers`` not a non-empty mapping of HierarchicalForager, or a bad
            ``join_at`` entry.
    """

    def __init__(
        self,
        foragers: Mapping[str, HierarchicalForager],
        *,
        join_at: Mapping[str, int] | None = None,
        exact: bool = False,
    ) -> None:
        if not isinstance(foragers, Mapping) or not foragers:
            raise ValueError(
                f"foragers must be a non-empty dict of agent_id -> HierarchicalForager; got "
                f"{foragers!r}"
            )
        for agent, forager in foragers.items():
            if not isinstance(forager, HierarchicalForager):
                raise ValueError(
                    f"foragers[{agent!r}] must be a HierarchicalForager; got "
                    f"{type(forager).__name__}"
                )
        join_at = dict(join_at or {})
        for agent, step in join_at.items():
            if agent not in foragers:
                raise ValueError(f"join_at names {agent!r}, which is not in foragers")
            if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
                raise ValueError(f"join_at[{agent!r}] must be an int >= 0; got {step!r}")
        if not isinstance(exact, bool):
            raise ValueError(f"exact must be a bool; got {exact!r}")
        self.agents = tuple(sorted(foragers))  # the batch order: never the dict's order
        self._members = [
            (foragers[a], int(join_at.get(a, 0)))
            for a in self.agents
            if foragers[a].condition != "passive"  # a = p: no task to recompose
        ]
        self.agents = tuple(a for a in self.agents if foragers[a].condition != "passive")
        self._version = -1  # the view version of the last scan
        self._tables: ViewTables | None = None
        self._next_due = 0  # no member can be due before this step (same version)
        self.exact = exact
        self.batches = 0  # batches of >= 2 recomposed so far
        self.recomposed = 0  # foragers recomposed in those batches

    def prepare(self, view: object, states: Mapping[str, object], step: int = 0) -> int:
        """Recompose every forager of the group that acts at ``step`` and is due at ``view``.

        Args:
            view: the library view every member reads this step.
            states: agent_id -> the observation (state index) the forager acts from.
            step: the env step (from 1), to leave out foragers that have not joined yet.

        Returns:
            the number of foragers recomposed here (0 if fewer than 2 were due: a lone due
            forager recomposes itself in ``act``, exactly as without this class).
        """
        if type(states) is not dict and not isinstance(states, Mapping):
            raise ValueError(
                f"states must be a dict of agent_id -> observation; got {type(states).__name__}"
            )
        if (
            type(step) is not int
            and (isinstance(step, bool) or not isinstance(step, (int, np.integer)))
            or step < 0
        ):
            raise ValueError(f"step must be an int >= 0; got {step!r}")
        if not hasattr(view, "layers") or not hasattr(view, "version"):
            raise ValueError(
                f"view must be a library view (SharedTaskLibrary.view()); got {type(view).__name__}"
            )
        if not view.layers or view.config.higher_interval < 1:
            return 0
        if view.version == self._version and step < self._next_due:
            return 0  # nobody can be due yet: own steps only grow by one a step
        interval = view.config.higher_interval
        due: list[tuple[HierarchicalForager, int]] = []
        next_due = step + interval
        if self._tables is None or self._tables.view is not view:
            self._tables = ViewTables(view, self._tables)
        rows = self._tables.rows
        for (forager, joins), agent in zip(self._members, self.agents, strict=True):
            if step <= joins:
                next_due = min(next_due, joins + 1)
                continue
            state = _state(states.get(agent), forager.n_states)
            if state is None:
                continue  # act raises on it
            if view is not forager._view:
                forager._bind(view)
                # act's per-state rows are a function of (view, state): one dict for the group
                forager._rows = rows
            if forager._version != view.version or forager._since_refresh >= interval:
                due.append((forager, state))
            else:
                next_due = min(next_due, step + interval - forager._since_refresh)
        self._version = view.version
        self._next_due = next_due
        if len(due) < 2:
            return 0
        base = view.layers[0]
        batches: dict[tuple, list[tuple[HierarchicalForager, int]]] = {}
        for forager, state in due:
            forager._here = state
            forager._prepare_base(view, base)
            forager._version = view.version
            forager._since_refresh = 0
            key = (forager.condition, id(forager._dense))
            batches.setdefault(key, []).append((forager, state))
        with np.errstate(divide="ignore"):  # log 0 = -inf, as _composed_log_factor allows
            for batch in batches.values():
                recompose_batch(view, base, batch, self.exact, self._tables)
        self.batches += 1
        self.recomposed += len(due)
        return len(due)


def shared_groups(
    foragers: Mapping[str, object],
    libraries: Mapping[str, object],
    *,
    join_at: Mapping[str, int] | None = None,
    exact: bool = False,
) -> list[tuple[object, SharedRecomposition]]:
    """(library, group) for every library read by two or more non-passive hierarchical
    foragers, in the order of the libraries' first (sorted) forager.

    Raises:
        ValueError: ``foragers`` or ``libraries`` not mappings.
    """
    if not isinstance(foragers, Mapping) or not isinstance(libraries, Mapping):
        raise ValueError("foragers and libraries must be dicts keyed by agent_id")
    members: dict[int, tuple[object, dict]] = {}
    for agent in sorted(foragers):
        forager, library = foragers[agent], libraries.get(agent)
        if library is None or not isinstance(forager, HierarchicalForager):
            continue
        if forager.condition == "passive":
            continue
        members.setdefault(id(library), (library, {}))[1][agent] = forager
    join_at = dict(join_at or {})
    return [
        (
            library,
            SharedRecomposition(
                group, join_at={a: join_at[a] for a in group if a in join_at}, exact=exact
            ),
        )
        for library, group in members.values()
        if len(group) >= 2
    ]


def _state(observation: object, n_states: int) -> int | None:
    """The state index of a valid observation, else None (act reports the error)."""
    kind = type(observation)
    if kind is bool or not (kind is int or isinstance(observation, np.integer)):
        return None
    state = int(observation)
    return state if 0 <= state < n_states else None
