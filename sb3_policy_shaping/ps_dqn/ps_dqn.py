from typing import Any, ClassVar, TypeVar

from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback

from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
from sb3_policy_shaping.common.feedback import PolicyShapingMixin
from sb3_policy_shaping.ps_dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, PolicyShapingDQNPolicy
from sb3_policy_shaping.teachers.base import Teacher

SelfPolicyShapingDQN = TypeVar("SelfPolicyShapingDQN", bound="PolicyShapingDQN")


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
    :param consistency: C in [0, 1], the assumed probability that a label is right (the paper sets C = P)
    :param attenuation: alpha in (0, 1): the feedback's clamping interval shrinks as ``0.5 alpha^t``
    :param feedback_stop: number of steps during which the teacher gives feedback (>= 0)
    :param n_feedback_heads: size of the feedback ensemble (>= 1)
    :param feedback_learning_rate: learning rate of the ensemble (Adam)
    :param feedback_l2: L2 regularisation of the ensemble's weights (>= 0)
    :param feedback_normalize_observations: whether the ensemble standardises flat (``Box``) observations feature by
        feature, with the mean and standard deviation of the labelled observations
    :param feedback_batch_size: minibatch size of the ensemble's training
    :param feedback_gradient_steps: gradient steps each time the ensemble is trained
    :param feedback_net_arch: layer sizes of the ensemble's shared base (default [64, 64])
    :param feedback_head_arch: hidden layer sizes of each head (default none: linear heads)
    :param feedback_train_freq: train the ensemble every this many steps while feedback comes
    :param feedback_train_freq_after_stop: train it every this many steps after ``feedback_stop``
    :param feedback_gradient_steps_after_stop: gradient steps per training after ``feedback_stop``
        (default: ``feedback_gradient_steps``; fewer make the long tail of a run cheaper)
    :param kwargs: the parameters of ``BoltzmannDQN`` (``learning_rate``, ``buffer_size``, ``temperature_initial``,
        ``double_q``, ``tensorboard_log``, ``policy_kwargs``, ``seed``, ...)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: PolicyShapingDQNPolicy

    def __init__(
        self,
        policy: str | type[PolicyShapingDQNPolicy],
        env: GymEnv | str,
        teacher: Teacher | Any | None = None,
        consistency: float = 1.0,
        attenuation: float = 0.99999,
        feedback_stop: int = 10_000,
        n_feedback_heads: int = 5,
        feedback_learning_rate: float = 5e-3,
        feedback_l2: float = 1e-4,
        feedback_normalize_observations: bool = True,
        feedback_batch_size: int = 256,
        feedback_gradient_steps: int = 4,
        feedback_net_arch: list[int] | None = None,
        feedback_head_arch: list[int] | None = None,
        feedback_train_freq: int = 10,
        feedback_train_freq_after_stop: int = 50,
        feedback_gradient_steps_after_stop: int | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        self._init_policy_shaping(consistency, attenuation)
        policy_kwargs = self._init_feedback(
            teacher,
            feedback_stop,
            feedback_batch_size,
            feedback_gradient_steps,
            feedback_train_freq,
            feedback_train_freq_after_stop,
            policy_kwargs,
            feedback_gradient_steps_after_stop,
            n_feedback_heads=n_feedback_heads,
            feedback_learning_rate=feedback_learning_rate,
            feedback_l2=feedback_l2,
            feedback_normalize_observations=feedback_normalize_observations,
            feedback_net_arch=feedback_net_arch,
            feedback_head_arch=feedback_head_arch,
        )
        super().__init__(policy, env, policy_kwargs=policy_kwargs, _init_setup_model=_init_setup_model, **kwargs)

    def learn(
        self: SelfPolicyShapingDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "PolicyShapingDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPolicyShapingDQN:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
