"""Deep Policy Shaping and its baselines for Stable-Baselines3."""

from sb3_policy_shaping.rendering import default_offscreen_rendering

default_offscreen_rendering()  # before MuJoCo is imported (by the environments)

from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN  # noqa: E402
from sb3_policy_shaping.boltzmann_qrdqn import BoltzmannQRDQN  # noqa: E402
from sb3_policy_shaping.common.callbacks import FeedbackTrainingCallback, TeacherFeedbackCallback  # noqa: E402
from sb3_policy_shaping.envs import SPARSE_REACHER_ID, DiscreteSparseReacherEnv, register_envs  # noqa: E402
from sb3_policy_shaping.ps_dqn import PolicyShapingDQN  # noqa: E402
from sb3_policy_shaping.ps_qrdqn import PolicyShapingQRDQN  # noqa: E402
from sb3_policy_shaping.tamer_dqn import TamerDQN  # noqa: E402
from sb3_policy_shaping.version import __version__  # noqa: E402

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
