"""
What an algorithm needs to learn from a teacher's labels, shared by DQN-TAMER and Deep Policy Shaping: on the
policy side a network trained on the labels (``FeedbackNetPolicyMixin``), on the algorithm side the teacher, the
feedback buffer, the protocol's two callbacks and the training loop of that network (``FeedbackMixin``).
"""

import io
import pathlib
import warnings
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.save_util import load_from_pkl, load_from_zip_file, save_to_pkl
from stable_baselines3.common.type_aliases import MaybeCallback, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import obs_as_tensor

from sb3_policy_shaping.checks import check_positive_int
from sb3_policy_shaping.common.boltzmann import BoltzmannExplorationMixin, BoltzmannPolicyMixin
from sb3_policy_shaping.common.callbacks import (
    FeedbackTrainingCallback,
    LabelingCallback,
    TeacherFeedbackCallback,
    callbacks_in,
    find_callback,
)
from sb3_policy_shaping.common.feedback_buffer import FeedbackBuffer, FeedbackSamples
from sb3_policy_shaping.common.feedback_ensemble import FeedbackEnsemble
from sb3_policy_shaping.common.feedback_settings import FeedbackSettings, Settings, merge_policy_kwargs, resolve_auto
from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.common.policies import ActingObs, make_adam, set_training_flags
from sb3_policy_shaping.common.queries import QuerySchedule
from sb3_policy_shaping.common.running_moments import RunningMoments
from sb3_policy_shaping.subnormals import subnormals_flushed
from sb3_policy_shaping.teachers.base import Teacher, as_teacher, check_teacher_observation_space


class FeedbackNetPolicyMixin(BoltzmannPolicyMixin):
    """
    Gives a Boltzmann policy a network trained on teacher feedback (``feedback_net``) and its optimizer
    (``feedback_optimizer``, Adam with L2 regularisation ``feedback_l2``). The network's features extractor is
    of the same class as the policy's (a CNN for images, a combined extractor for ``Dict`` observations), but
    its own instance. ``feedback_updates`` counts the gradient steps it has had.

    The algorithm fills these parameters in from its ``FeedbackSettings``:

    :param feedback_learning_rate: learning rate of the feedback network
    :param feedback_l2: L2 regularisation coefficient of its weights (the loss gets ``l2 * ||w||^2``)
    :param feedback_normalize_observations: whether the feedback network standardises flat observations with the
        statistics of the labelled ones (see ``FeedbackEnsemble``)
    :param feedback_net_arch: layer sizes of the feedback network's base (default [64, 64])
    :param feedback_representation: what the feedback network reads (``"raw"``, ``"dynamics"`` or ``"q_features"``:
        see ``FeedbackEnsemble``); with ``"dynamics"`` its ``DynamicsModel`` is a part of it, trained by the same
        optimizer
    """

    feedback_net: FeedbackEnsemble
    feedback_updates: th.Tensor

    def __init__(
        self,
        *args: Any,
        feedback_learning_rate: float = FeedbackSettings.feedback_learning_rate,
        feedback_l2: float = FeedbackSettings.feedback_l2,
        feedback_normalize_observations: bool = FeedbackSettings.feedback_normalize_observations,
        feedback_net_arch: list[int] | None = FeedbackSettings.feedback_net_arch,
        feedback_representation: str = FeedbackSettings.feedback_representation,
        **kwargs: Any,
    ) -> None:
        self.feedback_representation = feedback_representation
        self.feedback_learning_rate = feedback_learning_rate
        self.feedback_l2 = feedback_l2
        self.feedback_normalize_observations = feedback_normalize_observations
        self.feedback_net_arch = [64, 64] if feedback_net_arch is None else list(feedback_net_arch)
        super().__init__(*args, **kwargs)

    def make_feedback_net(self) -> FeedbackEnsemble:
        """The feedback network, on the policy's device."""
        raise NotImplementedError

    def _make_feedback_ensemble(self, n_heads: int, head_arch: list[int]) -> FeedbackEnsemble:
        features_extractor = self.make_features_extractor()
        assert isinstance(self.action_space, spaces.Discrete)  # (the algorithm has checked it)
        return FeedbackEnsemble(
            self.observation_space,
            self.action_space,
            features_extractor=features_extractor,
            features_dim=features_extractor.features_dim,
            n_heads=n_heads,
            net_arch=self.feedback_net_arch,
            head_arch=head_arch,
            activation_fn=self.activation_fn,
            normalize_images=self.normalize_images,
            normalize_observations=self.feedback_normalize_observations,
            representation=self.feedback_representation,
            q_network=self._q_value_network() if self.feedback_representation == "q_features" else None,
        ).to(self.device)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.feedback_net = self.make_feedback_net()
        # Adam's (coupled) weight decay adds wd * w to the gradient: the gradient of (wd / 2) ||w||^2
        self.feedback_optimizer = make_adam(
            self.feedback_net.parameters(), self.feedback_learning_rate, weight_decay=2.0 * self.feedback_l2
        )
        # A float buffer, as every entry of an SB3 policy's state_dict (exact to 2^24 updates; MPS has no float64)
        self.register_buffer("feedback_updates", th.tensor(0.0, dtype=th.float32, device=self.device))
        self.feedback_net.set_training_mode(False)

    def feedback_outputs_numpy(self, obs: ActingObs) -> np.ndarray:
        """The feedback network's outputs, shape (batch, n_heads, n_actions), float64; with NumPy when it can."""
        outputs = self.feedback_net.numpy_twin(obs)
        if outputs is None:
            if isinstance(obs, np.ndarray):  # (from predict's NumPy path)
                obs = obs_as_tensor(obs, self.device)
            with th.no_grad():
                outputs = self.feedback_net(obs).cpu().numpy()
        return outputs.astype(np.float64)

    @property
    def has_feedback(self) -> bool:
        """Whether the feedback network has been trained at all (before that it carries no information)."""
        return self.buffer_values.get("feedback_updates") > 0

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            feedback_learning_rate=self.feedback_learning_rate,
            feedback_l2=self.feedback_l2,
            feedback_normalize_observations=self.feedback_normalize_observations,
            feedback_net_arch=self.feedback_net_arch,
            feedback_representation=self.feedback_representation,
        )
        return data


class FeedbackMixin(BoltzmannExplorationMixin):
    """
    What a Boltzmann-exploring algorithm needs to learn from a teacher: a teacher, a ``FeedbackBuffer``, the two callbacks
    of the paper's protocol (attached by ``learn`` itself when a teacher is given), the training of the policy's
    ``feedback_net`` on the buffer, and the (atomic) saving and loading of the feedback buffer.
    The settings are those of ``FeedbackSettings``, kept as attributes of the same names.

    An algorithm calls ``_init_feedback`` in its constructor, before its parent's, and defines
    ``_feedback_loss(samples) -> (loss, scalars to log)``; its policy is a ``FeedbackNetPolicyMixin`` policy
    (checked when the model is set up).
    """

    policy: FeedbackNetPolicyMixin
    teacher: Teacher | None
    feedback_buffer: FeedbackBuffer
    attenuation: float
    feedback_stop: int
    feedback_batch_size: int
    feedback_gradient_steps: int
    feedback_gradient_steps_after_stop: int | None
    feedback_train_freq: int
    feedback_train_freq_after_stop: int
    feedback_query: str
    feedback_budget: int | None
    #: Which steps the teacher is asked about (kept with the model: a continued run keeps what is left of its budget)
    query_schedule: QuerySchedule
    #: Whether the algorithm can choose queries by its uncertainty (``feedback_query="uncertainty"``)
    uncertainty_queries: bool = False
    policy_partner: type = FeedbackNetPolicyMixin

    def _init_feedback(
        self, teacher: Teacher | Any | None, policy_kwargs: dict[str, Any] | None, *settings: Settings
    ) -> dict[str, Any]:
        """
        Keep the teacher and the (checked) settings as attributes, before the parent algorithm builds anything.

        :param teacher: the source of feedback (a ``Teacher``, a callable ``(observations, actions) -> labels``, or
            ``None``)
        :param policy_kwargs: the user's ``policy_kwargs``
        :param settings: the algorithm's settings (a ``FeedbackSettings``, and those of its own)
        :return: the ``policy_kwargs`` to give the parent: the user's, with the settings the policy takes
        """
        self.teacher = None if teacher is None else as_teacher(teacher)
        given = next(group for group in settings if isinstance(group, FeedbackSettings))
        feedback = resolve_auto(given, self.uncertainty_queries)
        settings = tuple(feedback if group is given else group for group in settings)
        if feedback.feedback_query == "uncertainty" and not self.uncertainty_queries:
            raise ValueError(
                f"feedback_query: {type(self).__name__} has no feedback ensemble to be uncertain with: "
                "use 'every_step' or 'random' (or PolicyShapingDQN for 'uncertainty')"
            )
        policy_values: dict[str, Any] = {}
        for group in settings:
            for name, value in group.algorithm_values().items():
                setattr(self, name, value)
            policy_values.update(group.policy_values())
        self._logged_no_teacher = False
        self._label_sources: list[LabelingCallback] = []  # those of the learn() that runs
        self._statistics_size = -1  # labels behind the feedback network's observation statistics (-1: none yet)
        self._statistics_buffer: FeedbackBuffer | None = None  # the buffer they come from
        # The running moments of its observations (float64), where they are flat
        self._statistics_moments: RunningMoments | None = None
        self._diagnostics_batch: FeedbackSamples | None = None  # the last minibatch of the last training
        self._diagnostics_logged = True  # whether the logs have had the diagnostics since the last training
        return merge_policy_kwargs(policy_kwargs, type(self).__name__, **policy_values)

    def _setup_model(self) -> None:
        super()._setup_model()
        # A buffer may already be there: loaded with save(include=["feedback_buffer"])
        if not isinstance(getattr(self, "feedback_buffer", None), FeedbackBuffer):
            assert isinstance(self.action_space, spaces.Discrete)  # (make_discrete_env has checked it)
            self.feedback_buffer = FeedbackBuffer(self.observation_space, self.action_space, self.device)
        if not isinstance(getattr(self, "query_schedule", None), QuerySchedule):  # (a loaded model has its own)
            seed = None if self.seed is None else self.seed + 1
            self.query_schedule = QuerySchedule(self.feedback_query, self.feedback_budget, self.feedback_stop, seed=seed)
        self._check_teacher()

    def query_scores(self) -> np.ndarray | None:
        """
        How little the model knows about the action of the current step in each environment (higher: less), from
        what acting has computed; ``None`` when it has nothing (see ``feedback_query="uncertainty"``).
        """
        return None

    def _check_teacher(self) -> None:
        if self.teacher is not None and self.observation_space is not None:
            check_teacher_observation_space(self.teacher, self.observation_space)

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        if self.teacher is not None:
            self.teacher = as_teacher(self.teacher)  # a teacher given to load() as a plain callable
            self._check_teacher()
        callbacks = list(callback) if isinstance(callback, list) else ([] if callback is None else [callback])
        given = CallbackList([item for item in callbacks if isinstance(item, BaseCallback)])
        extra: list[BaseCallback] = []
        # A TeacherFeedbackCallback, else any other source of labels (e.g. a person: HumanFeedbackCallback)
        teacher_callback = find_callback(given, TeacherFeedbackCallback) or find_callback(given, LabelingCallback)
        if self.teacher is not None and teacher_callback is None:
            teacher_callback = TeacherFeedbackCallback(self.teacher, self.feedback_stop, verbose=self.verbose)
            extra.append(teacher_callback)
        has_teacher = teacher_callback is not None
        training_callback = find_callback(given, FeedbackTrainingCallback)
        if training_callback is None and (has_teacher or len(self.feedback_buffer) > 0):
            training_callback = FeedbackTrainingCallback(self.feedback_train_freq, self.feedback_train_freq_after_stop)
            extra.append(training_callback)
        if isinstance(training_callback, FeedbackTrainingCallback) and teacher_callback is not None:
            training_callback.teacher_feedback_stop = getattr(teacher_callback, "feedback_stop", None)
        if not has_teacher and not self._logged_no_teacher:
            self._logged_no_teacher = True
            if self.policy.has_feedback or len(self.feedback_buffer) > 0:  # e.g. a loaded model
                consequence = "no new labels; the feedback network acts with what it has learnt"
            else:
                consequence = "it learns as a Boltzmann-exploring agent (the feedback factor stays uniform)"
            self.logger.log(f"{type(self).__name__}: no teacher and no TeacherFeedbackCallback, so {consequence}")
        # (a plain function, which SB3 wraps itself when it comes alone, must be wrapped to join a list)
        wrapped = [item if isinstance(item, BaseCallback) else ConvertCallback(item) for item in callbacks]
        initialised = super()._init_callback([*wrapped, *extra], progress_bar)
        self._label_sources = [item for item in callbacks_in(initialised) if isinstance(item, LabelingCallback)]
        return initialised

    def _on_learn_exit(self) -> None:
        super()._on_learn_exit()
        # The sources of labels hear that learn() has ended, also when it failed; one that fails to let go does not
        # stop the others, nor replace the error learn() may be raising
        sources, self._label_sources = self._label_sources, []
        for source in sources:
            try:
                source.on_learn_exit()
            except Exception as error:
                warnings.warn(f"{type(source).__name__}.on_learn_exit failed: {error!r}", stacklevel=2)

    def current_observations(self) -> np.ndarray | dict[str, np.ndarray]:
        """
        The observations the actions of the current step were taken in (during a step's callbacks), as the
        environment gave them (before ``VecNormalize``): what a teacher labels.
        """
        observations = self._last_original_obs if self._vec_normalize_env is not None else self._last_obs
        assert observations is not None, "current_observations: called outside of learn()"
        return observations

    def _feedback_loss(self, samples: FeedbackSamples, with_scalars: bool = False) -> tuple[th.Tensor, dict[str, float]]:
        """
        The loss of the feedback network on a batch of feedback.

        :param samples: the batch
        :param with_scalars: whether to also compute the diagnostics to log (``feedback/<name>``)
        :return: the loss and the diagnostics (empty without ``with_scalars``)
        """
        raise NotImplementedError

    def train_feedback(self, gradient_steps: int | None = None, batch_size: int | None = None) -> float | None:
        """
        Train the policy's feedback network on the feedback buffer.

        :param gradient_steps: number of gradient steps (default: ``feedback_gradient_steps``)
        :param batch_size: minibatch size (default: ``feedback_batch_size``)
        :return: the mean loss, or ``None`` if there is no feedback yet
        """
        gradient_steps = self.feedback_gradient_steps if gradient_steps is None else gradient_steps
        batch_size = self.feedback_batch_size if batch_size is None else batch_size
        gradient_steps = check_positive_int(gradient_steps, "gradient_steps")
        batch_size = check_positive_int(batch_size, "batch_size")
        if len(self.feedback_buffer) == 0:
            return None
        policy = self.policy
        self._update_observation_statistics()
        optimizer = policy.feedback_optimizer
        losses: list[float] = []
        unlabelled_scalars: dict[str, list[float]] = {}
        # (subnormal weights of dead units would slow every product down several times: see subnormals)
        with subnormals_flushed():
            self._before_feedback_training()
            set_training_flags(policy.feedback_net, True)
            for _ in range(gradient_steps):
                samples = self.feedback_buffer.sample(batch_size, env=self._vec_normalize_env)
                loss, _ = self._feedback_loss(samples)
                losses.append(loss.item())
                transitions = self._unlabelled_batch(batch_size)
                if transitions is not None:
                    unlabelled_loss, scalars = self._unlabelled_loss(transitions)
                    loss = loss + unlabelled_loss
                    for key, value in scalars.items():
                        unlabelled_scalars.setdefault(key, []).append(value)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
            # DQN.train clips the gradient norm over all the policy's parameters: it must find only the Q-network's
            optimizer.zero_grad(set_to_none=True)
            set_training_flags(policy.feedback_net, False)
        # Only the last diagnostics before a log are written: they are computed when the logs are (dump_logs)
        self._diagnostics_batch, self._diagnostics_logged = samples, False
        updates = policy.buffer_values.get("feedback_updates") + gradient_steps
        policy.buffer_values.set("feedback_updates", updates)
        mean_loss = float(np.mean(losses))
        # Before the first learn() (e.g. pre-training on a loaded feedback buffer) there is no logger yet
        logger = getattr(self, "_logger", None)
        if logger is not None:
            logger.record("feedback/loss", mean_loss)
            logger.record("feedback/n_updates", round(updates), exclude="tensorboard")
            for key, values in unlabelled_scalars.items():
                logger.record(f"feedback/{key}", float(np.mean(values)))
        return mean_loss

    def _learns_from_unlabelled(self) -> bool:
        """Whether the feedback network's training also reads unlabelled transitions of the replay buffer."""
        return self.policy.feedback_net.dynamics is not None

    def _unlabelled_batch(self, batch_size: int) -> ReplayBufferSamples | None:
        """A minibatch of the replay buffer's transitions for the losses without labels (``None``: none needed, or
        the buffer is empty, e.g. a feedback buffer trained on before any step)."""
        replay_buffer = getattr(self, "replay_buffer", None)
        if not self._learns_from_unlabelled() or replay_buffer is None or replay_buffer.size() == 0:
            return None
        return replay_buffer.sample(batch_size, env=self._vec_normalize_env)

    def _unlabelled_loss(self, transitions: ReplayBufferSamples) -> tuple[th.Tensor, dict[str, float]]:
        """
        The feedback network's loss on transitions without labels (added to the labels' loss at each gradient step)
        and its diagnostics (logged as ``feedback/<name>``): with ``feedback_representation="dynamics"``, its
        ``DynamicsModel``'s.

        :param transitions: a minibatch of the replay buffer
        """
        feedback_net = self.policy.feedback_net
        if feedback_net.dynamics is None:
            return th.zeros((), device=self.device), {}
        loss = feedback_net.representation_loss(transitions.observations, transitions.next_observations, transitions.actions)
        return loss, {"representation_loss": loss.item()}

    def feedback_diagnostics(self) -> dict[str, float]:
        """
        The feedback network's diagnostics (``_feedback_loss``'s scalars, logged as ``feedback/<name>``: e.g. the
        heads' spread and their accuracy on the labels), on the last minibatch of the last training, with the
        network as it is now; empty before any training.
        """
        samples = self._diagnostics_batch
        if samples is None:
            return {}
        with th.no_grad(), subnormals_flushed():
            _, scalars = self._feedback_loss(samples, with_scalars=True)
        return scalars

    def dump_logs(self) -> None:
        """Write the logs, as SB3 does, with the feedback network's diagnostics since the last training."""
        if not self._diagnostics_logged:
            for key, value in self.feedback_diagnostics().items():
                self.logger.record(f"feedback/{key}", value)
            self._diagnostics_logged = True
        super().dump_logs()

    def _before_feedback_training(self) -> None:
        """What to do with the feedback network as it is before a training (it has not trained on the new labels)."""

    def _update_observation_statistics(self) -> None:
        """Give the feedback network's observation standardisation (if any) the statistics of the labelled
        observations, when there are new ones (as the network sees them: through VecNormalize if the env has one)."""
        feedback_net = self.policy.feedback_net
        buffer = self.feedback_buffer
        size = len(buffer)
        normalizer = feedback_net.observation_normalizer
        if normalizer is None or (size == self._statistics_size and self._statistics_buffer is buffer):
            return
        moments = self._statistics_moments if self._statistics_buffer is buffer else None
        if self._vec_normalize_env is not None or not isinstance(buffer.observations, np.ndarray):
            # (VecNormalize's own statistics change as it goes: all the labelled observations are normalised again)
            assert isinstance(buffer.observations, np.ndarray)  # (a normalizer is only made for a flat Box)
            observations = buffer.observations[:size]
            if self._vec_normalize_env is not None:
                observations = np.asarray(self._vec_normalize_env.normalize_obs(observations))
            feedback_net.set_observation_statistics(observations)
            self._statistics_moments = None
        elif size > 0:
            # Running moments over the labels added since the last training: no pass over the whole buffer each time
            start = self._statistics_size
            if moments is None or not 0 <= start <= size:
                moments, start = RunningMoments(), 0
                self._statistics_moments = moments
            moments.add(buffer.observations[start:size])
            normalizer.set_moments(*moments.moments())
        self._statistics_size, self._statistics_buffer = size, buffer

    def save_feedback_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """
        Save the feedback buffer as a pickle file (written atomically: a crash leaves the old file intact).

        :param path: where to save it (``.pkl`` is added when the path has no extension)
        """
        atomic_write(path, lambda file: save_to_pkl(file, self.feedback_buffer, self.verbose), suffix="pkl")

    def load_feedback_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """
        Load a feedback buffer saved by ``save_feedback_buffer``.

        :param path: the file (``.pkl`` is tried when the path is not found)
        """
        buffer = load_from_pkl(path, self.verbose)
        if not isinstance(buffer, FeedbackBuffer):
            raise TypeError(f"path: expected a saved FeedbackBuffer, got a {type(buffer).__name__}")
        buffer.device = self.device
        self.feedback_buffer = buffer
        self._statistics_size = -1  # the observation statistics are taken again from this buffer

    def set_parameters(
        self,
        load_path_or_dict: str | pathlib.Path | io.BufferedIOBase | dict[str, Any],
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        """
        Load parameters as SB3 does; also from a file whose Q-network optimizer was made over all the policy's
        parameters (SB3 < 2.4 made DQN's so, the online network's first: SB3's own ``test_save_load_no_target_params``
        makes such a file), keeping the online network's state as SB3's ``load`` does for DQN.

        :param load_path_or_dict: a saved model (zip file) or the dict of its state dicts
        :param exact_match: whether the state dicts must match exactly
        :param device: where to load the parameters
        """
        params: dict[str, Any]
        if isinstance(load_path_or_dict, dict):
            params = load_path_or_dict
        else:
            _, loaded, _ = load_from_zip_file(load_path_or_dict, device=device, load_data=False)
            params = loaded or {}
        try:
            super().set_parameters(params, exact_match=exact_match, device=device)
        except ValueError as error:
            optimizer_state: Any = params.get("policy.optimizer", {})
            saved = optimizer_state.get("param_groups", [{}])[0].get("params")
            policy = self.policy
            n_optimized = len(policy.optimizer.param_groups[0]["params"])
            if saved is None or len(saved) != len(list(policy.parameters())) or len(saved) == n_optimized:
                raise
            params = {**params, "policy.optimizer": dict(params["policy.optimizer"])}  # (not the caller's dict)
            groups = [dict(group) for group in params["policy.optimizer"]["param_groups"]]
            groups[0]["params"] = saved[:n_optimized]
            params["policy.optimizer"]["param_groups"] = groups
            super().set_parameters(params, exact_match=exact_match, device=device)
            warnings.warn(
                f"{type(self).__name__}: the saved optimizer of the Q-network covered all the policy's parameters (as "
                f"SB3 < 2.4 made it); its state was truncated to the online network's. Save the model again to keep "
                f"it so. Original error: {error}"
            )

    def _excluded_save_params(self) -> list[str]:
        # The teacher may be a person behind a GUI; the buffer is saved on its own, like the replay buffer
        # (_statistics_size describes the buffer, which a loaded model does not have)
        return [
            *super()._excluded_save_params(),
            "teacher",
            "feedback_buffer",
            "_label_sources",
            "_statistics_size",
            "_statistics_buffer",
            "_statistics_moments",
            "_diagnostics_batch",
            "_diagnostics_logged",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "policy.feedback_optimizer"], variables
