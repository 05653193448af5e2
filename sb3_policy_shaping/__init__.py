"""Deep Policy Shaping and its baselines for Stable-Baselines3."""

from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
from sb3_policy_shaping.boltzmann_qrdqn import BoltzmannQRDQN
from sb3_policy_shaping.common.callbacks import FeedbackTrainingCallback, TeacherFeedbackCallback
from sb3_policy_shaping.envs import SPARSE_REACHER_ID, DiscreteSparseReacherEnv, register_envs
from sb3_policy_shaping.ps_dqn import PolicyShapingDQN
from sb3_policy_shaping.ps_qrdqn import PolicyShapingQRDQN
from sb3_policy_shaping.tamer_dqn import TamerDQN
from sb3_policy_shaping.version import __version__

register_envs()

__all__ = [
    "SPARSE_REACHER_ID",
    "BoltzmannDQN",
    "BoltzmannQRDQN",
    "DiscreteSparseReacherEnv",
    "FeedbackTrainingCallback",
    "PolicyShapingDQN",
    "PolicyShapingQRDQN",
    "TamerDQN",
    "TeacherFeedbackCallback",
    "__version__",
]
