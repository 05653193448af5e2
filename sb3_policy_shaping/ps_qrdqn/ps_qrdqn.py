from typing import Any, ClassVar, TypeVar

from sb3_contrib import QRDQN
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback

from sb3_policy_shaping.common.boltzmann import BoltzmannExplorationMixin, make_discrete_env
from sb3_policy_shaping.common.feedback import PolicyShapingMixin
from sb3_policy_shaping.ps_qrdqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, PolicyShapingQRDQNPolicy
from sb3_policy_shaping.teachers.base import Teacher

SelfPolicyShapingQRDQN = TypeVar("SelfPolicyShapingQRDQN", bound="PolicyShapingQRDQN")


class PolicyShapingQRDQN(PolicyShapingMixin, BoltzmannExplorationMixin, QRDQN):
    """
    Deep Policy Shaping on sb3-contrib's QR-DQN: the paper's claim that DPS shapes any off-policy algorithm with
    an action distribution. Q is the mean of the quantiles; exploration is Boltzmann over Q (eq. 4), shaped by the
    feedback ensemble as in ``PolicyShapingDQN`` (eq. 5), with the same teacher, callbacks, schedule, save/load and
    TensorBoard scalars. Without a teacher it is a QR-DQN with Boltzmann exploration (the baseline to compare with).
    QR-DQN's own targets are kept (no Double-Q).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param teacher: the source of feedback (see ``PolicyShapingDQN``)
    :param consistency: C in [0, 1], the assumed probability that a label is right
    :param attenuation: alpha in (0, 1): the clamping interval shrinks as ``0.5 alpha^t``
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
    :param temperature_initial: T_0, the Boltzmann temperature at step 0 (> 0)
    :param temperature_final: T_min, the temperature it decays to (> 0)
    :param temperature_decay: time constant of the decay, in environment steps (> 0)
    :param learning_rate: QR-DQN's learning rate (the paper's DQN value, 1e-4, by default)
    :param target_update_interval: steps between target network updates (the paper's 2500 by default)
    :param kwargs: the other parameters of ``QRDQN`` (``buffer_size``, ``policy_kwargs``, ``seed``, ...),
        except the epsilon-greedy ones
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: PolicyShapingQRDQNPolicy

    def __init__(
        self,
        policy: str | type[PolicyShapingQRDQNPolicy],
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
        temperature_initial: float = 100.0,
        temperature_final: float = 0.05,
        temperature_decay: float = 25_000.0,
        learning_rate: float = 1e-4,
        target_update_interval: int = 2500,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        self._init_boltzmann(temperature_initial, temperature_final, temperature_decay)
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
        super().__init__(
            policy,
            make_discrete_env(env, verbose),
            learning_rate=learning_rate,
            target_update_interval=target_update_interval,
            # No epsilon-greedy: exploration is the Boltzmann policy's own sampling
            exploration_fraction=0.0,
            exploration_initial_eps=0.0,
            exploration_final_eps=0.0,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )

    def learn(
        self: SelfPolicyShapingQRDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "PolicyShapingQRDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPolicyShapingQRDQN:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
