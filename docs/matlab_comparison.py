"""Numbers for docs/matlab_comparison.md: case E, MATLAB construction vs our default, one
convention at a time.

Run from the repository root: ``python docs/matlab_comparison.py``. Reads the reference numbers in
``tests/data/matlab-hmlmdp/E_fourrooms_13x13_nmf_k4_RI0.1`` (the package's copy of the public
MATLAB code's numbers; its README says how they were made).

Every variant uses the same NMF factors D (NMF_D.csv) unless it says otherwise, the goal `$` at
(12, 12) with reward 7, R_I = -0.1 and lambda = 1. Reported per variant: the higher layer's
subtask-to-subtask block (row form, k x k) as the largest absolute difference from the MATLAB
block and its diagonal; the mass of one abstract step that leaves the subtasks; the higher-layer
interior rewards; and the instruction sent down from the top-left room's subtask (s2 = 2 in
MATLAB's 1-based numbering).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mlmdp_marl.execution import instruction
from mlmdp_marl.gridworld import grid_lmdp, room_labels
from mlmdp_marl.hierarchy import augment_layer, build_hierarchy, higher_layer_lmdp
from mlmdp_marl.matlab_reference import (
    build_matlab_hierarchy,
    matlab_grid_lmdp,
    matlab_higher_boundary_reward,
    matlab_higher_layer_lmdp,
    matlab_subtask_access,
    matlab_task_reward,
)
from mlmdp_marl.nmf import full_basis_block

CASE = (
    Path(__file__).resolve().parents[1]
    / "tests"
    / "data"
    / "matlab-hmlmdp"
    / "E_fourrooms_13x13_nmf_k4_RI0.1"
)
R_I = -0.1
GOAL_REWARD = 7.0
TOP_LEFT = 1  # 0-based subtask of the top-left room (MATLAB factor 2)


def load() -> tuple[list[str], np.ndarray]:
    text_map = (CASE / "map.txt").read_text().splitlines()
    D = np.loadtxt(CASE / "NMF_D.csv", delimiter=",")
    return text_map, D


def summary(name: str, higher_lmdp, rb_next, k: int, scale: float, reference=None) -> dict:
    P = higher_lmdp.passive_dynamics.toarray()
    block = P[:k, :k]
    layer = augment_layer(higher_lmdp, None, layer=1)
    r_t = instruction(layer, TOP_LEFT, rb_next, instruction_scale=scale)
    return {
        "name": name,
        "block": block,
        "diagonal": np.diag(block),
        "exit_mass": P[:k, k:].sum(axis=1),
        "reward": higher_lmdp.state_reward[:k],
        "instruction": r_t,
        "max_diff": None if reference is None else float(np.abs(block - reference).max()),
    }


def our_grid_access(text_map: list[str], D: np.ndarray, lmdp, cells, alpha: float = 0.05):
    """MATLAB's D rows (column-major square ids) mapped to our row-major interior states."""
    n_rows = len(text_map)
    ids = cells[:, 1] * n_rows + cells[:, 0]
    return alpha * D[ids[lmdp.interior_states]] / D.max()


def main() -> None:
    text_map, D = load()
    k = D.shape[1]
    rows = []

    # 0. MATLAB as is (reproduces the reference to 1e-14; tests/test_matlab_reference.py)
    matlab = build_matlab_hierarchy(text_map, subtask_factors=D, state_reward=R_I)
    task = matlab_task_reward(matlab.grid, goal=GOAL_REWARD)
    rb_next = matlab_higher_boundary_reward(matlab.lower, task)
    reference = matlab.higher.lmdp.passive_dynamics.toarray()[:k, :k]
    rows.append(
        summary("0 MATLAB (tomov/RL, case E)", matlab.higher.lmdp, rb_next, k, 100.0, reference)
    )

    # 1. E13-E15 on the same lower chain: real exits (its 169 copies) join the higher layer
    spec = higher_layer_lmdp(matlab.lower, higher_layer_reward="constant")
    rows.append(summary("1 + E14-E15 stack, copies as exits", spec, task, k, 100.0, reference))

    # 2. copies virtual: only the goal keeps its copy (an exit with 0.05, row scaled by 0.95)
    grid = matlab_grid_lmdp(text_map, full=False, state_reward=R_I)
    lower = augment_layer(grid.lmdp, matlab_subtask_access(grid, D))
    virtual = higher_layer_lmdp(lower, higher_layer_reward="constant")
    goal_task = matlab_task_reward(grid, goal=GOAL_REWARD)
    rows.append(
        summary("2 + copies virtual (goal copy kept)", virtual, goal_task, k, 100.0, reference)
    )
    conditional = matlab_higher_layer_lmdp(lower)
    rows.append(
        summary(
            "2b virtual copies, MATLAB higher exits",
            conditional,
            matlab_higher_boundary_reward(lower, goal_task),
            k,
            100.0,
            reference,
        )
    )

    # 3. the goal square is a boundary state itself (our grid convention), stay weight still 2
    lmdp, cells = grid_lmdp(
        text_map, goal_cells=[(11, 11)], state_reward=R_I, goal_reward=GOAL_REWARD, stay_weight=2.0
    )
    ours = augment_layer(lmdp, our_grid_access(text_map, D, lmdp, cells))
    goal_state = higher_layer_lmdp(ours, higher_layer_reward="constant")
    rows.append(
        summary(
            "3 + goal is a boundary state", goal_state, np.array([GOAL_REWARD]), k, 100.0, reference
        )
    )

    # 4. E16 expected higher-layer rewards instead of the constant R_I
    expected = higher_layer_lmdp(ours, higher_layer_reward="expected")
    rows.append(
        summary("4 + E16 higher rewards", expected, np.array([GOAL_REWARD]), k, 100.0, reference)
    )

    # 5. beta_r = 30 (our default) instead of 100
    rows.append(summary("5 + beta_r = 30", expected, np.array([GOAL_REWARD]), k, 30.0, reference))

    # 6. stay weight 1 (our grid default) instead of 2
    lmdp1, cells1 = grid_lmdp(
        text_map, goal_cells=[(11, 11)], state_reward=R_I, goal_reward=GOAL_REWARD, stay_weight=1.0
    )
    ours1 = augment_layer(lmdp1, our_grid_access(text_map, D, lmdp1, cells1))
    stay1 = higher_layer_lmdp(ours1)
    rows.append(summary("6 + stay weight 1", stay1, np.array([GOAL_REWARD]), k, 30.0, reference))

    # 7. our NMF (KL, multiplicative updates, 'columns' start) on our full basis
    hierarchy = build_hierarchy(lmdp1, [k])
    labels = room_labels(text_map)[lmdp1.interior_states]
    factors = hierarchy.layers[0].subtask_factors.subtask_desirability
    # order our factors like MATLAB's (TR, TL, BL, BR) through the room labels (TL0 TR1 BL2 BR3)
    room_of_factor = [
        int(np.bincount(labels[labels >= 0], weights=factors[labels >= 0, t]).argmax())
        for t in range(k)
    ]
    matlab_room_order = [1, 0, 2, 3]
    order = [room_of_factor.index(room) for room in matlab_room_order]
    ours_nmf = augment_layer(lmdp1, 0.05 * factors[:, order] / factors.max())
    nmf_higher = higher_layer_lmdp(ours_nmf)
    rows.append(
        summary(
            "7 + our KL NMF (= our default)",
            nmf_higher,
            np.array([GOAL_REWARD]),
            k,
            30.0,
            reference,
        )
    )
    default = build_hierarchy(lmdp1, [k])
    assert default.layers[1].lmdp.n_states == nmf_higher.n_states

    # full-basis copy mass: 0.05 exactly with 0.95 scaling vs eps / (1 + eps)
    copy_block = full_basis_block(lmdp1, boundary_mass=0.05)
    copy_block_exact = full_basis_block(lmdp1, boundary_mass=0.05 / 0.95)
    copy_ratio = float(np.abs(np.log(copy_block_exact / copy_block)).max())

    purity = []
    for t in range(k):
        column = factors[:, t]
        purity.append(max(column[labels == r].sum() for r in range(4)) / column.sum())

    np.set_printoptions(precision=3, suppress=True, linewidth=120)
    print(
        "| variant | max abs diff of P_TT vs MATLAB | diagonal of P_TT | exit mass per step "
        "| higher r_i | instruction from TL subtask |"
    )
    print("|---|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['name']} | {row['max_diff']:.3f} | {np.round(row['diagonal'], 3)} | "
            f"{np.round(row['exit_mass'], 3)} | {np.round(row['reward'], 2)} | "
            f"{np.round(row['instruction'], 2)} |"
        )
    print(f"\nMATLAB higher boundary rewards log(Pt z): {np.round(rb_next, 3)}")
    print(
        f"full-basis copy mass 0.05 exact vs 0.05/(1+0.05): max |log ratio| of the NMF input "
        f"= {copy_ratio:.3f}"
    )
    print(f"our KL-NMF factors: share of mass in their room {np.round(purity, 3)}")
    print("MATLAB (stand-in ALS) factors: see NMF_room_masses.csv (0.91-0.95)")


if __name__ == "__main__":
    main()
