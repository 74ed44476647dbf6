"""Foragers: the hierarchical LMDP agent and its baselines, all with ``act`` / ``observe``."""

from mlmdp_marl.agents.base import Forager
from mlmdp_marl.agents.config import ForagerConfig, split_settings
from mlmdp_marl.agents.hierarchical import CONDITIONS, HierarchicalForager
from mlmdp_marl.agents.qlearning import EXPLORATIONS, QLearningForager, boltzmann_probabilities
from mlmdp_marl.agents.random_walker import RandomWalker
from mlmdp_marl.agents.sweeper import SweeperForager

__all__ = [
    "CONDITIONS",
    "EXPLORATIONS",
    "Forager",
    "ForagerConfig",
    "HierarchicalForager",
    "QLearningForager",
    "RandomWalker",
    "SweeperForager",
    "boltzmann_probabilities",
    "split_settings",
]
