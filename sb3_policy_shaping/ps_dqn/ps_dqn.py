from typing import ClassVar

from stable_baselines3.common.policies import BasePolicy

from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
from sb3_policy_shaping.common.feedback import PolicyShapingMixin
from sb3_policy_shaping.common.feedback_settings import takes_settings
from sb3_policy_shaping.common.policies import policy_aliases_of
from sb3_policy_shaping.ps_dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, PolicyShapingDQNPolicy


@takes_settings
class PolicyShapingDQN(PolicyShapingMixin, BoltzmannDQN):
    """
    Deep Policy Shaping (DPS) on a Double DQN with Boltzmann exploration.

    A feedback ensemble (a shared base with ``n_feedback_heads`` sigmoid heads) learns P(a is optimal | s) from a
    teacher's binary labels with the consistency loss (eq. 2-3), and the agent samples its actions from
    ``pi ∝ softmax(Q / T(t)) * clamp(pi_F, 0.5 - beta(t), 0.5 + beta(t))``, ``beta(t) = 0.5 attenuation^t`` (eq. 5).
    The DQN learns from the environment's rewards as usual.

    With a ``teacher``, ``learn`` attaches a ``TeacherFeedbackCallback`` (labels every step until
    ``feedback_stop``) and a ``FeedbackTrainingCallback`` (trains the ensemble every ``feedback_train_freq``
    steps, every ``feedback_train_freq_after_stop`` once feedback has stopped). Without one (and without such
    callbacks passed to ``learn``) the feedback factor is uniform and this is a ``BoltzmannDQN``.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param teacher: the source of feedback (a ``Teacher`` or a callable ``(observations, actions) -> labels``),
        e.g. ``NoisyTeacher(load_reacher_oracle(), correctness=0.75)``; not saved with the model
    :param kwargs: the parameters of ``BoltzmannDQN`` (``learning_rate``, ``buffer_size``, ``temperature_initial``,
        ``double_q``, ``tensorboard_log``, ``seed``, ...)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = policy_aliases_of(MlpPolicy, CnnPolicy, MultiInputPolicy)
    policy: PolicyShapingDQNPolicy
