from sb3_policy_shaping.common.callbacks import (
    FeedbackLearner,
    FeedbackTrainingCallback,
    LabelingCallback,
    TeacherFeedbackCallback,
)
from sb3_policy_shaping.common.feedback_buffer import FeedbackBuffer, FeedbackSamples
from sb3_policy_shaping.common.feedback_ensemble import FeedbackEnsemble
from sb3_policy_shaping.common.feedback_settings import FeedbackSettings, ShapingSettings
from sb3_policy_shaping.common.recent_steps import RecentSteps
from sb3_policy_shaping.common.shaping import (
    attenuation_weight,
    boltzmann_temperature,
    consistency_loss,
    shaped_action_probs,
    shaped_log_probs,
    shaping_beta,
)

__all__ = [
    "FeedbackBuffer",
    "FeedbackEnsemble",
    "FeedbackLearner",
    "FeedbackSamples",
    "FeedbackSettings",
    "FeedbackTrainingCallback",
    "LabelingCallback",
    "RecentSteps",
    "ShapingSettings",
    "TeacherFeedbackCallback",
    "attenuation_weight",
    "boltzmann_temperature",
    "consistency_loss",
    "shaped_action_probs",
    "shaped_log_probs",
    "shaping_beta",
]
