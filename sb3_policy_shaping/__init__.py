"""Deep Policy Shaping and its baselines for Stable-Baselines3."""

from importlib.metadata import PackageNotFoundError, version

from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
from sb3_policy_shaping.boltzmann_qrdqn import BoltzmannQRDQN
from sb3_policy_shaping.common.callbacks import FeedbackTrainingCallback, TeacherFeedbackCallback
from sb3_policy_shaping.envs import SPARSE_REACHER_ID, DiscreteSparseReacherEnv, register_envs
from sb3_policy_shaping.ps_dqn import PolicyShapingDQN
from sb3_policy_shaping.ps_qrdqn import PolicyShapingQRDQN
from sb3_policy_shaping.tamer_dqn import TamerDQN

try:
    __version__ = version("sb3-policy-shaping")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"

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
