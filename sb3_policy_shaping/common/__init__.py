from sb3_policy_shaping.common.callbacks import FeedbackTrainingCallback, TeacherFeedbackCallback
from sb3_policy_shaping.common.feedback_buffer import FeedbackBuffer, FeedbackSamples
from sb3_policy_shaping.common.feedback_ensemble import FeedbackEnsemble
from sb3_policy_shaping.common.shaping import (
    boltzmann_log_probs,
    boltzmann_temperature,
    consistency_loss,
    shaped_action_probs,
    shaped_log_probs,
    shaping_beta,
)

__all__ = [
    "FeedbackBuffer",
    "FeedbackEnsemble",
    "FeedbackSamples",
    "FeedbackTrainingCallback",
    "TeacherFeedbackCallback",
    "boltzmann_log_probs",
    "boltzmann_temperature",
    "consistency_loss",
    "shaped_action_probs",
    "shaped_log_probs",
    "shaping_beta",
]
