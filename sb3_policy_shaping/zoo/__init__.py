"""
rl-zoo3 support: the package's algorithms under zoo names, Optuna samplers with the paper's ranges, and YAML-
friendly teacher callbacks. ``python -m sb3_policy_shaping.zoo train|enjoy ...`` registers them and runs rl-zoo3's
own ``train`` / ``enjoy`` with all their options; rl-zoo3's files are not touched.
"""

from sb3_policy_shaping.zoo.algorithms import (
    ZOO_NAMES,
    register_algorithms,
    sample_boltzmann_params,
    sample_feedback_params,
    zoo_algorithms,
)
from sb3_policy_shaping.zoo.callbacks import OracleFeedbackCallback, make_oracle

__all__ = [
    "ZOO_NAMES",
    "OracleFeedbackCallback",
    "make_oracle",
    "register_algorithms",
    "sample_boltzmann_params",
    "sample_feedback_params",
    "zoo_algorithms",
]
