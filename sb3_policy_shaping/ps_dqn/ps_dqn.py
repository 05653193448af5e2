from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_policy_shaping import paper
from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
from sb3_policy_shaping.common.feedback_settings import FeedbackSettings, ShapingSettings
from sb3_policy_shaping.common.policies import policy_aliases_of
from sb3_policy_shaping.common.policy_shaping import PolicyShapingMixin
from sb3_policy_shaping.ps_dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, PolicyShapingDQNPolicy
from sb3_policy_shaping.teachers.base import Teacher


class PolicyShapingDQN(PolicyShapingMixin, BoltzmannDQN):
    """
    Deep Policy Shaping (DPS) on a Double DQN with Boltzmann exploration.

    A feedback ensemble (a shared base with ``n_feedback_heads`` sigmoid heads) learns P(a is optimal | s) from a
    teacher's binary labels with the consistency loss (eq. 2-3), and the agent samples its actions from
    ``pi ∝ softmax(Q / T(t)) * clamp(pi_F, 0.5 - beta(t), 0.5 + beta(t))``, ``beta(t) = 0.5 attenuation^t`` (eq. 5).
    The DQN learns from the environment's rewards as usual. What DPS adds to ``BoltzmannDQN`` is in
    ``sb3_policy_shaping.common.policy_shaping`` (the feedback loss and the shaped acting, shared with
    ``PolicyShapingQRDQN``) and ``sb3_policy_shaping.common.feedback`` (the teacher, the buffer, the training loop,
    shared with ``TamerDQN``).

    With a ``teacher``, ``learn`` attaches a ``TeacherFeedbackCallback`` (labels every step until
    ``feedback_stop``) and a ``FeedbackTrainingCallback`` (trains the ensemble every ``feedback_train_freq``
    steps, every ``feedback_train_freq_after_stop`` once feedback has stopped). Without one (and without such
    callbacks passed to ``learn``) the feedback factor is uniform and this is a ``BoltzmannDQN``.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param teacher: the source of feedback (a ``Teacher`` or a callable ``(observations, actions) -> labels``),
        e.g. ``NoisyTeacher(load_reacher_oracle(), correctness=0.75)``; not saved with the model
    :param learning_rate: The learning rate, it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1) default 1 for hard update
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (see ``train_freq``)
        Set to ``-1`` means to do as many gradient steps as steps done in the environment during the rollout.
    :param replay_buffer_class: Replay buffer class to use (for instance ``HerReplayBuffer``).
        If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
    :param n_steps: When n_step > 1, uses n-step returns (with the NStepReplayBuffer) for the Q-value targets
    :param target_update_interval: update the target network every ``target_update_interval`` environment steps.
    :param temperature_initial: T_0, the Boltzmann temperature at step 0 (> 0)
    :param temperature_final: T_min, the temperature it decays to (> 0)
    :param temperature_decay: time constant of the decay, in environment steps (> 0)
    :param double_q: use Double-DQN targets (the online network picks the next action, the target network
        evaluates it); ``False`` gives SB3's DQN target
    :param max_grad_norm: The maximum value for the gradient clipping
    :param consistency: C in [0, 1], the assumed probability that a label is right (the paper sets C = P), or
        ``"auto"``: estimated online from the labels, for each trainer (see ``ConsistencyEstimator``)
    :param consistency_prior: with ``consistency="auto"``, the consistency assumed before any label, in [0.5, 1)
    :param n_feedback_heads: size of the feedback ensemble (>= 1)
    :param feedback_head_arch: hidden layer sizes of each head (default none: linear heads)
    :param feedback_bootstrap: the probability, in (0, 1], that a label is in a head's view of the labels: each head
        trains on its own view (an online bootstrap), so that the heads' spread measures what the agent has not
        been told. 1: every head trains on every label (the paper, whose heads differ only by their initialisation).
        Default (``None``): 0.5 with ``feedback_query="uncertainty"``, which uses the spread, else 1 (the views cost
        learning speed when every step is labelled: see the docs' queries page)
    :param feedback_pseudo_labels: the threshold tau in (0.5, 1) above which the ensemble labels unlabelled pairs
        itself: pairs of the replay buffer (observation, action taken) on which every head's probability that the
        action is optimal is above tau (label 1) or below 1 - tau (label 0) are learnt from with those labels, at
        ``feedback_pseudo_label_weight`` (SURF, Park et al. 2022). ``None``: off (the paper)
    :param feedback_pseudo_label_weight: the weight of the pseudo-labels' loss beside the labels' (> 0)
    :param feedback_positive_others_weight: in [0, 1]: each label "optimal" also labels every other action of its
        observation "not optimal" at this weight (as advice does, see ``AdviceTeacher``); 0: not (the paper)
    :param attenuation: alpha in (0, 1): the feedback's influence decays as ``alpha^t`` (DPS clamps pi_F to
        ``0.5 +- 0.5 alpha^t``, DQN-TAMER weighs its human reward by ``alpha^t``)
    :param feedback_stop: number of steps during which the teacher gives feedback (>= 0)
    :param feedback_learning_rate: learning rate of the feedback network (Adam, fused where torch can)
    :param feedback_l2: L2 regularisation of the feedback network's weights (>= 0): the loss gets ``l2 * ||w||^2``
    :param feedback_normalize_observations: whether the feedback network standardises flat (``Box``) observations
        feature by feature, with the mean and standard deviation of the labelled observations (the paper does not)
    :param feedback_net_arch: layer sizes of the feedback network's base (default [64, 64])
    :param feedback_batch_size: minibatch size of the feedback network's training (>= 1)
    :param feedback_gradient_steps: gradient steps each time the feedback network is trained (>= 1)
    :param feedback_gradient_steps_after_stop: gradient steps per training after ``feedback_stop`` (>= 1; default 1:
        the labels no longer change, and more buy nothing measurable, see the ablation in the docs; ``None``: as many as
        ``feedback_gradient_steps``)
    :param feedback_train_freq: train the feedback network every this many steps while feedback comes (>= 1)
    :param feedback_train_freq_after_stop: train it every this many steps after ``feedback_stop`` (>= 1)
    :param feedback_query: which steps of the feedback period the teacher is asked about: ``"every_step"`` (the
        paper), ``"random"`` (``feedback_budget`` steps drawn at random), ``"uncertainty"`` (the steps where the
        feedback ensemble's heads disagree most on the action taken, spread over the period; Deep Policy Shaping only)
        or ``"auto"`` (the default: every step without a budget, else the package's measured best way to spend the
        budget, ``queries.budget_choice``)
    :param feedback_budget: the number of labels to ask for in the feedback period (1 to ``feedback_stop``;
        ``None``: no limit, only with ``"every_step"`` or ``"auto"``)
    :param feedback_representation: what the feedback network reads: ``"raw"`` (the observation, the paper),
        ``"dynamics"`` (the observation, through a base also trained without labels on the replay buffer's
        transitions: the change of observation an action makes, and the action between two observations; flat
        ``Box`` observations only) or ``"q_features"`` (the Q-network's last hidden layer, detached)
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param policy_kwargs: additional arguments to be passed to the policy on creation (the feedback network's
        settings are given as the algorithm's own)
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = policy_aliases_of(MlpPolicy, CnnPolicy, MultiInputPolicy)
    policy: PolicyShapingDQNPolicy

    def __init__(
        self,
        policy: str | type[PolicyShapingDQNPolicy],
        env: GymEnv | str,
        teacher: Teacher | Any | None = None,
        *,
        learning_rate: float | Schedule = paper.DQN_LEARNING_RATE,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 4,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_update_interval: int = paper.TARGET_UPDATE_INTERVAL,
        temperature_initial: float = paper.TEMPERATURE_INITIAL,
        temperature_final: float = paper.TEMPERATURE_FINAL,
        temperature_decay: float = paper.TEMPERATURE_DECAY,
        double_q: bool = True,
        max_grad_norm: float = 10,
        consistency: float | str = 1.0,
        consistency_prior: float = 0.8,
        n_feedback_heads: int = 5,
        feedback_head_arch: list[int] | None = None,
        feedback_bootstrap: float | None = None,
        feedback_pseudo_labels: float | None = None,
        feedback_pseudo_label_weight: float = 0.5,
        feedback_positive_others_weight: float = 0.0,
        attenuation: float = 0.99999,
        feedback_stop: int = paper.FEEDBACK_STOP,
        feedback_learning_rate: float = 5e-3,
        feedback_l2: float = 1e-4,
        feedback_normalize_observations: bool = True,
        feedback_net_arch: list[int] | None = None,
        feedback_batch_size: int = 256,
        feedback_gradient_steps: int = 4,
        feedback_gradient_steps_after_stop: int | None = 1,
        feedback_train_freq: int = paper.FEEDBACK_TRAIN_FREQ,
        feedback_train_freq_after_stop: int = paper.FEEDBACK_TRAIN_FREQ_AFTER_STOP,
        feedback_query: str = "auto",
        feedback_budget: int | None = None,
        feedback_representation: str = "raw",
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        arguments = locals()  # (the settings classes take their fields from the signature by name)
        policy_kwargs = self._init_shaping(
            teacher,
            policy_kwargs,
            FeedbackSettings.from_arguments(arguments),
            ShapingSettings.from_arguments(arguments),
        )
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            target_update_interval=target_update_interval,
            temperature_initial=temperature_initial,
            temperature_final=temperature_final,
            temperature_decay=temperature_decay,
            double_q=double_q,
            max_grad_norm=max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )
