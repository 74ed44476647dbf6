"""mlmdp-marl: hierarchical RL with multitask linearly-solvable MDPs."""

from importlib.metadata import PackageNotFoundError as _NoDistribution
from importlib.metadata import version as _distribution_version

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

try:  # one source: the installed distribution's metadata (pyproject.toml)
    __version__ = _distribution_version("mlmdp-marl")
except _NoDistribution:  # a source tree that is not installed
    __version__ = "0+unknown"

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

from mlmdp_marl.execution import (  # noqa: E402
    DEFAULT_INSTRUCTION_SCALE,
    RolloutResult,
    activate,
    hierarchical_rollout,
    instruction,
)
from mlmdp_marl.hierarchy import (  # noqa: E402
    HIGHER_REWARD_CLIP,
    FirstExitFlows,
    Hierarchy,
    HierarchyLayer,
    augment_layer,
    build_hierarchy,
    first_exit_flows,
    higher_layer_lmdp,
    membership_access,
)
from mlmdp_marl.nmf import (  # noqa: E402
    NMFOptions,
    SubtaskFactors,
    closed_full_basis_block,
    discover_subtasks,
    full_basis_block,
    initial_factors,
    kl_divergence,
    multiplicative_update_nmf,
    subtask_access,
)
from mlmdp_marl.subtask_plots import plot_subtasks, subtask_images  # noqa: E402

__all__ += [
    "DEFAULT_INSTRUCTION_SCALE",
    "HIGHER_REWARD_CLIP",
    "FirstExitFlows",
    "Hierarchy",
    "HierarchyLayer",
    "NMFOptions",
    "RolloutResult",
    "SubtaskFactors",
    "activate",
    "augment_layer",
    "build_hierarchy",
    "closed_full_basis_block",
    "discover_subtasks",
    "first_exit_flows",
    "full_basis_block",
    "hierarchical_rollout",
    "higher_layer_lmdp",
    "initial_factors",
    "instruction",
    "kl_divergence",
    "membership_access",
    "multiplicative_update_nmf",
    "plot_subtasks",
    "subtask_access",
    "subtask_images",
]
