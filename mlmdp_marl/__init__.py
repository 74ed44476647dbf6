"""mlmdp-marl: hierarchical RL with multitask linearly-solvable MDPs."""

from mlmdp_marl.lmdp import LMDP, row_normalise
from mlmdp_marl.solve import (
    ConvergenceWarning,
    Factorization,
    LMDPSolution,
    factorize,
    optimal_policy,
    policy_row,
    power_iteration,
    sample_next_state,
    solve_desirability,
)

__version__ = "0.1.0"

__all__ = [
    "LMDP",
    "ConvergenceWarning",
    "Factorization",
    "LMDPSolution",
    "factorize",
    "optimal_policy",
    "policy_row",
    "power_iteration",
    "row_normalise",
    "sample_next_state",
    "solve_desirability",
]

from mlmdp_marl.multitask import (  # noqa: E402
    TaskBasis,
    TaskWeightFit,
    compose,
    compose_log,
    fit_task_weights,
    full_basis_lmdp,
    solve_full_basis,
    solve_task_basis,
)

__all__ += [
    "TaskBasis",
    "TaskWeightFit",
    "compose",
    "compose_log",
    "fit_task_weights",
    "full_basis_lmdp",
    "solve_full_basis",
    "solve_task_basis",
]

from mlmdp_marl.experience import Experience  # noqa: E402
from mlmdp_marl.zlearning import (  # noqa: E402
    Transitions,
    ZLearningResult,
    learning_rate,
    multitask_z_update,
    sample_transitions,
    z_learning,
    z_update,
)

__all__ += [
    "Experience",
    "Transitions",
    "ZLearningResult",
    "learning_rate",
    "multitask_z_update",
    "sample_transitions",
    "z_learning",
    "z_update",
]
