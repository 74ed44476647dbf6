"""Reproduce the public MATLAB HMLMDP reference numbers to 1e-10 relative.

Cases A (small map, map subtasks), C (four-rooms, one S per room) and E (four-rooms, NMF k = 4,
R_I = -0.1, factors D read from NMF_D.csv). Our side builds the map with the MATLAB conventions
(mlmdp_marl.matlab_reference) and runs our own E12/E8 (augment_layer), first-exit flows,
composition, policies and instruction. Relative error: |ours - ref| / |ref| entrywise where
ref != 0, and ours == 0 (to 1e-300) where ref == 0; desirabilities and weights above 1e15 are
compared in log space.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mlmdp_marl.execution import instruction
from mlmdp_marl.matlab_reference import (
    MATLAB_INSTRUCTION_SCALE,
    build_matlab_hierarchy,
    matlab_higher_boundary_reward,
    matlab_task_reward,
)
from mlmdp_marl.solve import optimal_policy

# The numbers of the public MATLAB HMLMDP code (cases A, C, E), kept in tests/data: see its README.
REFERENCE = Path(__file__).resolve().parent / "data" / "matlab-hmlmdp"
CASES = {
    "A": ("A_small_3x5", -1.0),
    "C": ("C_fourrooms_13x13_S", -1.0),
    "E": ("E_fourrooms_13x13_nmf_k4_RI0.1", -0.1),
}
RTOL = 1e-10


def _matrix(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", ndmin=2)


def _vector(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=1)


def _checks(folder: Path) -> dict[str, float]:
    lines = (folder / "checks.csv").read_text().splitlines()[1:]
    return {line.rsplit(",", 1)[0]: float(line.rsplit(",", 1)[1]) for line in lines}


def _nonzeros(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """Column-form (row = next, col = current) 1-based triplets -> dense row-form matrix."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    out = np.zeros(shape)
    out[data[:, 1].astype(int) - 1, data[:, 0].astype(int) - 1] = data[:, 2]
    return out


def relative_error(ours: np.ndarray, ref: np.ndarray) -> float:
    ours, ref = np.asarray(ours, dtype=float), np.asarray(ref, dtype=float)
    assert ours.shape == ref.shape
    same_inf = np.isinf(ref) & (ours == ref)
    zero = (ref == 0) & ~same_inf
    assert np.all(np.abs(ours[zero]) <= 1e-300), "non-zero where the reference is 0"
    rest = ~zero & ~same_inf
    if not rest.any():
        return 0.0
    return float(np.max(np.abs(ours[rest] - ref[rest]) / np.abs(ref[rest])))


def log_relative_error(ours_log: np.ndarray, ref: np.ndarray) -> float:
    """Compare log(ours) with log(ref) (absolute in log space = relative in linear space)."""
    with np.errstate(divide="ignore"):
        ref_log = np.log(ref)
    finite = np.isfinite(ref_log)
    assert np.all(np.isneginf(ours_log[~finite]) | (np.exp(ours_log[~finite]) <= 1e-300))
    return float(np.max(np.abs(ours_log[finite] - ref_log[finite])))


class Case:
    """Our MATLAB-convention construction of one case, with index maps to the MATLAB ids."""

    def __init__(self, name: str) -> None:
        folder_name, state_reward = CASES[name]
        self.folder = REFERENCE / folder_name
        text_map = (self.folder / "map.txt").read_text().splitlines()
        factors = None
        if (self.folder / "NMF_D.csv").exists():
            factors = _matrix(self.folder / "NMF_D.csv")
        self.model = build_matlab_hierarchy(
            text_map, subtask_factors=factors, state_reward=state_reward
        )
        grid = self.model.grid
        lower = self.model.lower
        self.n_squares = grid.n_squares
        self.n_boundary = grid.lmdp.n_boundary
        self.n_subtasks = lower.n_subtasks
        n_i = grid.lmdp.n_interior
        # MATLAB 0-based id of each of our augmented lower states
        self.matlab_id = np.concatenate(
            [
                grid.square_ids - 1,
                self.n_squares + np.arange(self.n_boundary),
                self.n_squares + self.n_boundary + np.arange(self.n_subtasks),
            ]
        )
        self.n_matlab = self.n_squares + self.n_boundary + self.n_subtasks
        self.walls = np.setdiff1d(np.arange(self.n_squares), grid.square_ids - 1)
        self.n_interior = n_i
        self.task = matlab_task_reward(grid)
        self.rb_next = matlab_higher_boundary_reward(lower, self.task)
        self.checks = _checks(self.folder)

    def to_matlab_rows(self, ours: np.ndarray) -> np.ndarray:
        """Our rows over augmented lower states -> MATLAB order (walls as zero rows)."""
        out = np.zeros((self.n_matlab,) + ours.shape[1:])
        out[self.matlab_id] = ours
        return out

    def lower_policy(self, subtask_reward: np.ndarray) -> np.ndarray:
        lower = self.model.lower
        log_z = lower.log_desirability(self.task, subtask_reward)
        policy = optimal_policy(lower.augmented_lmdp, log_z).toarray()
        out = np.zeros((self.n_matlab, self.n_matlab))
        out[np.ix_(self.matlab_id, self.matlab_id)] = policy
        out[self.n_squares :] = 0.0  # MATLAB keeps no rows for absorbing states
        return out

    def higher_log_z(self) -> np.ndarray:
        return self.model.higher.log_desirability(self.rb_next)

    def higher_policy(self) -> np.ndarray:
        higher = self.model.higher
        return optimal_policy(higher.lmdp, self.higher_log_z()).toarray()

    def instructions(self) -> np.ndarray:
        higher = self.model.higher
        return np.column_stack(
            [
                instruction(higher, s2, self.rb_next, instruction_scale=MATLAB_INSTRUCTION_SCALE)
                for s2 in range(self.n_subtasks)
            ]
        )


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request: pytest.FixtureRequest) -> Case:
    return Case(request.param)


def test_lower_augmented_dynamics(case: Case) -> None:
    ref = _nonzeros(case.folder / "L1_P_aug_nonzeros.csv", (case.n_matlab, case.n_matlab))
    ours = np.zeros_like(ref)
    P = case.model.lower.augmented_lmdp.passive_dynamics.toarray()
    interior = case.model.lower.augmented_lmdp.interior_states
    ours[np.ix_(case.matlab_id[interior], case.matlab_id)] = P[interior]
    assert relative_error(ours, ref) < 1e-14


def test_lower_basis(case: Case) -> None:
    ref = _matrix(case.folder / "L1_Zi.csv")
    lower = case.model.lower
    ours = np.zeros_like(ref)
    ours[case.matlab_id[: case.n_interior]] = lower.basis.desirability_basis[
        lower.augmented_lmdp.interior_states
    ]
    assert np.all(ref[case.walls] == 0)
    assert relative_error(ours, ref) < RTOL


def test_access_and_stack_identity(case: Case) -> None:
    ref = _matrix(case.folder / "L1_Pt_access.csv")
    lower = case.model.lower
    aug = lower.augmented_lmdp
    access = aug.passive_dynamics[aug.interior_states][:, lower.subtask_states].toarray()
    ours = np.zeros_like(ref)
    ours[:, case.matlab_id[: case.n_interior]] = access.T
    assert relative_error(ours, ref) < 1e-14
    flows = case.model.flows
    total = flows.subtask_to_subtask.sum(axis=1) + flows.subtask_to_boundary.sum(axis=1)
    np.testing.assert_allclose(total, flows.start_mass, rtol=1e-12, atol=0)


def test_higher_layer_dynamics(case: Case) -> None:
    flows = case.model.flows
    raw = _matrix(case.folder / "L2_Pi_raw_PtFPtT.csv")
    assert relative_error(flows.subtask_to_subtask.T, raw) < RTOL
    raw_b = _matrix(case.folder / "L2_Ptb_raw_PbFPtT.csv")
    if raw_b.size == case.n_boundary * case.n_subtasks:
        assert (
            relative_error(flows.subtask_to_boundary.T, raw_b.reshape(case.n_boundary, -1)) < RTOL
        )
    ref = _matrix(case.folder / "L2_P.csv")
    higher = case.model.higher.lmdp
    ours = higher.passive_dynamics.toarray().T
    k = case.n_subtasks
    ours[:, k:] = 0.0  # MATLAB leaves the columns of absorbing states empty
    assert relative_error(ours, ref) < RTOL
    reward = _vector(case.folder / "L2_R.csv")
    np.testing.assert_allclose(higher.state_reward[:k], reward[:k], rtol=1e-15)


def test_higher_layer_basis(case: Case) -> None:
    ref = _matrix(case.folder / "L2_Zi.csv")
    higher = case.model.higher
    ours = higher.basis.desirability_basis[higher.lmdp.interior_states]
    assert relative_error(ours, ref[: case.n_subtasks]) < RTOL


def test_higher_boundary_rewards(case: Case) -> None:
    ref = _vector(case.folder / "L2_rb_next_level.csv")
    assert relative_error(case.rb_next, ref) < RTOL


def test_higher_task_solution(case: Case) -> None:
    ref_z = _vector(case.folder / "L2_z.csv")
    log_z = case.higher_log_z()
    assert log_relative_error(log_z, ref_z) < RTOL
    ref_a = _matrix(case.folder / "L2_a.csv")
    ours = case.higher_policy().T
    ours[:, case.n_subtasks :] = 0.0
    assert relative_error(ours, ref_a) < RTOL


def test_instruction_for_every_higher_state(case: Case) -> None:
    ref = _matrix(case.folder / "rt_all.csv")
    ours = case.instructions()
    scale = np.abs(ref).max()
    assert np.max(np.abs(ours - ref)) / scale < RTOL
    assert relative_error(ours, ref) < 1e-9  # entrywise, including the smallest entries
    # E17 identity: sum_t r_t = beta_r (exit mass of P - exit mass of a)
    higher = case.model.higher.lmdp
    P = higher.passive_dynamics.toarray()
    a = case.higher_policy()
    k = case.n_subtasks
    np.testing.assert_allclose(
        ours.sum(axis=0),
        MATLAB_INSTRUCTION_SCALE * (P[:k, k:].sum(1) - a[:k, k:].sum(1)),
        rtol=0,
        atol=1e-11,
    )
    step = _vector(case.folder / "rt_from_step.csv")
    entered = int(case.checks["first_subtask_entered"]) - 1
    assert relative_error(ours[:, entered], step) < RTOL


def test_lower_task_before_and_after_instruction(case: Case) -> None:
    task_rb = _vector(case.folder / "task_rb_initial.csv")
    np.testing.assert_array_equal(task_rb[: case.n_boundary], case.task)
    initial = np.full(case.n_subtasks, -1.0)
    ref = _nonzeros(case.folder / "task_a_initial_nonzeros.csv", (case.n_matlab,) * 2)
    assert relative_error(case.lower_policy(initial), ref) < RTOL

    s2 = int(case.checks["s2_used_for_dump"]) - 1
    rt = case.instructions()[:, s2]
    after_rb = _vector(case.folder / "task_rb_after_rt.csv")
    assert relative_error(rt, after_rb[case.n_boundary :]) < RTOL
    ref = _nonzeros(case.folder / "task_a_after_rt_nonzeros.csv", (case.n_matlab,) * 2)
    assert relative_error(case.lower_policy(rt), ref) < RTOL
    # the desirability after the instruction reaches 1e23: compare log z
    ref_z = _vector(case.folder / "task_z_after_rt.csv")
    log_z = case.model.lower.log_desirability(case.task, rt)
    ours = np.full(case.n_matlab, -np.inf)
    ours[case.matlab_id] = log_z
    assert log_relative_error(ours, ref_z) < RTOL
