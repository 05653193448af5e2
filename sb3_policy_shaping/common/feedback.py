"""Learning from teacher feedback, shared by every algorithm of the package that uses it."""

import inspect
import io
import pathlib
import warnings
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_pkl, load_from_zip_file, save_to_pkl
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback

from sb3_policy_shaping.checks import check_positive_int
from sb3_policy_shaping.common.bootstrap import UNCERTAINTY_BOOTSTRAP, bootstrap_weights
from sb3_policy_shaping.common.callbacks import (
    FeedbackTrainingCallback,
    LabelingCallback,
    TeacherFeedbackCallback,
    find_callback,
)
from sb3_policy_shaping.common.consistency import ConsistencyEstimator
from sb3_policy_shaping.common.feedback_buffer import FeedbackBuffer, FeedbackSamples
from sb3_policy_shaping.common.feedback_settings import FeedbackSettings, Settings, ShapingSettings, merge_policy_kwargs
from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.common.policies import (
    FeedbackNetPolicyMixin,
    PolicyShapingPolicyMixin,
    set_training_flags,
)
from sb3_policy_shaping.common.queries import QuerySchedule, disagreement
from sb3_policy_shaping.common.running_moments import RunningMoments
from sb3_policy_shaping.common.shaping import (
    consistency_log_likelihood_grad,
    consistency_loss,
    ensemble_mean,
    head_probabilities,
    shaping_beta,
)
from sb3_policy_shaping.subnormals import subnormals_flushed
from sb3_policy_shaping.teachers.base import Teacher, as_teacher, check_teacher_observation_space

#: The version of the feedback settings of saved models (1: before ``feedback_bootstrap``, the queries and
#: ``consistency="auto"``, read as ``feedback_format = None``)
FEEDBACK_FORMAT = 2


#: The value of a setting in a model saved before it existed, where that is not its default (files saved before
#: ``feedback_gradient_steps_after_stop`` made as many gradient steps after the stop as before it)
SETTINGS_BEFORE_THEY_EXISTED: dict[str, Any] = {"feedback_gradient_steps_after_stop": None}


def accepted_keywords(cls: type, after: type) -> set[str]:
    """
    The keyword arguments that the constructors after ``after`` in ``cls``'s MRO accept, following ``**kwargs``
    from one constructor to the next (as ``super().__init__(**kwargs)`` does).
    """
    mro = cls.__mro__
    names: set[str] = set()
    for klass in mro[mro.index(after) + 1 :]:
        if "__init__" not in vars(klass):
            continue
        parameters = inspect.signature(vars(klass)["__init__"]).parameters
        names |= {name for name, p in parameters.items() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
        if not any(p.kind is p.VAR_KEYWORD for p in parameters.values()):
            break
    return names


def labelled_index(actions: th.Tensor, n_heads: int) -> th.Tensor:
    """The index of each labelled action in the feedback network's outputs (batch, n_heads, n_actions), for gather(2)."""
    return actions.long().view(-1, 1, 1).expand(-1, n_heads, 1)


class FeedbackMixin:
    """
    What an off-policy algorithm needs to learn from a teacher: a teacher, a ``FeedbackBuffer``, the two callbacks
    of the paper's protocol (attached by ``learn`` itself when a teacher is given), the training of the policy's
    ``feedback_net`` on the buffer, and the (atomic) saving and loading of the feedback buffer.
    The settings are those of ``FeedbackSettings``, kept as attributes of the same names.

    A subclass defines ``_feedback_loss(samples) -> (loss, scalars to log)``; its policy is a
    ``FeedbackNetPolicyMixin`` policy (checked when the model is set up).
    """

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
    #: The version of the settings a saved model has (files saved before there was one read as ``None``: their
    #: settings added since then take the values that give the earlier behaviour, see ``_upgrade_old_model``)
    feedback_format: int | None

    #: The groups of keyword arguments the algorithm takes on top of its parent's (see ``takes_settings``)
    settings_classes: tuple[type[Settings], ...] = (FeedbackSettings,)
    policy_partner: type = FeedbackNetPolicyMixin
    #: The documentation of the parameters of ``__init__`` below, for the algorithms' docstrings (``takes_settings``)
    init_parameter_docs: tuple[str, ...] = (
        ":param policy_kwargs: additional arguments to be passed to the policy on creation (the feedback network's",
        "    settings are given as the algorithm's own)",
        ":param _init_setup_model: Whether or not to build the network at the creation of the instance",
    )

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
        teacher: Teacher | Any | None = None,
        *,
        policy_kwargs: dict[str, Any] | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        # The settings are checked (and stored as attributes) before the parent builds anything
        given = set(kwargs)
        settings = [settings_class.pop_from(kwargs) for settings_class in self.settings_classes]
        unknown = sorted(set(kwargs) - accepted_keywords(type(self), FeedbackMixin))
        if unknown:
            raise TypeError(f"{type(self).__name__} got an unexpected keyword argument {unknown[0]!r}")
        self.teacher = None if teacher is None else as_teacher(teacher)
        if settings[-1].feedback_query == "uncertainty" and not self.uncertainty_queries:  # type: ignore[attr-defined]
            raise ValueError(
                f"feedback_query: {type(self).__name__} has no feedback ensemble to be uncertain with: "
                "use 'every_step' or 'random' (or PolicyShapingDQN for 'uncertainty')"
            )
        policy_values: dict[str, Any] = {}
        for group in settings:
            for name, value in group.algorithm_values().items():
                setattr(self, name, value)
            policy_values.update(group.policy_values())
        if not _init_setup_model:
            # SB3's load() puts the saved settings in place afterwards: a file saved before a setting existed keeps
            # the behaviour it had then, not the setting's default of today
            for name, value in SETTINGS_BEFORE_THEY_EXISTED.items():
                if name not in given:
                    setattr(self, name, value)
        self._logged_no_teacher = False
        # SB3's load() builds the model with _init_setup_model=False, then puts the saved attributes in place
        self.feedback_format = FEEDBACK_FORMAT if _init_setup_model else None
        self._statistics_size = -1  # labels behind the feedback network's observation statistics (-1: none yet)
        self._statistics_buffer: FeedbackBuffer | None = None  # the buffer they come from
        # The running moments of its observations (float64), where they are flat
        self._statistics_moments: RunningMoments | None = None
        self._diagnostics_batch: FeedbackSamples | None = None  # the last minibatch of the last training
        self._diagnostics_logged = True  # whether the logs have had the diagnostics since the last training
        self._resolve_settings()
        policy_kwargs = merge_policy_kwargs(policy_kwargs, type(self).__name__, **policy_values)
        super().__init__(policy, env, policy_kwargs=policy_kwargs, _init_setup_model=_init_setup_model, **kwargs)  # type: ignore[call-arg]

    def _setup_model(self) -> None:
        # Feedback networks of models saved without this setting did not standardise observations
        self.policy_kwargs.setdefault("feedback_normalize_observations", False)  # type: ignore[attr-defined]
        if self.feedback_format is None:
            self._upgrade_old_model()
        self.feedback_format = FEEDBACK_FORMAT
        super()._setup_model()  # type: ignore[misc]
        # A buffer may already be there: loaded with save(include=["feedback_buffer"])
        if not isinstance(getattr(self, "feedback_buffer", None), FeedbackBuffer):
            self.feedback_buffer = FeedbackBuffer(self.observation_space, self.action_space, self.device)  # type: ignore[attr-defined]
        if not isinstance(getattr(self, "query_schedule", None), QuerySchedule):  # (a loaded model has its own)
            seed = None if self.seed is None else self.seed + 1  # type: ignore[attr-defined]
            self.query_schedule = QuerySchedule(self.feedback_query, self.feedback_budget, self.feedback_stop, seed=seed)
        self._check_teacher()

    def _resolve_settings(self) -> None:
        """Give the settings whose default depends on others (``None``) their value."""

    def _upgrade_old_model(self) -> None:
        """Give a model loaded from a file saved before ``feedback_format`` the earlier behaviour of later settings."""

    def query_scores(self) -> np.ndarray | None:
        """
        How little the model knows about the action of the current step in each environment (higher: less), from
        what acting has computed; ``None`` when it has nothing (see ``feedback_query="uncertainty"``).
        """
        return None

    def _check_teacher(self) -> None:
        if self.teacher is not None and self.observation_space is not None:  # type: ignore[attr-defined]
            check_teacher_observation_space(self.teacher, self.observation_space)  # type: ignore[attr-defined]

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
            teacher_callback = TeacherFeedbackCallback(self.teacher, self.feedback_stop, verbose=self.verbose)  # type: ignore[attr-defined]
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
            self.logger.log(  # type: ignore[attr-defined]
                f"{type(self).__name__}: no teacher and no TeacherFeedbackCallback, so no feedback: "
                "it learns as a Boltzmann-exploring agent (the feedback factor stays uniform)"
            )
        # (a plain function, which SB3 wraps itself when it comes alone, must be wrapped to join a list)
        callbacks = [item if isinstance(item, BaseCallback) else ConvertCallback(item) for item in callbacks]
        return super()._init_callback([*callbacks, *extra], progress_bar)  # type: ignore[misc]

    def current_observations(self) -> np.ndarray | dict[str, np.ndarray]:
        """
        The observations the actions of the current step were taken in (during a step's callbacks), as the
        environment gave them (before ``VecNormalize``): what a teacher labels.
        """
        if self._vec_normalize_env is not None:  # type: ignore[attr-defined]
            return self._last_original_obs  # type: ignore[attr-defined]
        return self._last_obs  # type: ignore[attr-defined]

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
        policy = self.policy  # type: ignore[attr-defined]
        self._update_observation_statistics()
        optimizer = policy.feedback_optimizer
        losses: list[float] = []
        # (subnormal weights of dead units would slow every product down several times: see subnormals)
        with subnormals_flushed():
            self._before_feedback_training()
            # (the cheap switch of modes: nn.Module.train costs more than a gradient step's forward pass here)
            set_training_flags(policy.feedback_net, True)
            for _ in range(gradient_steps):
                samples = self.feedback_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[attr-defined]
                loss, _ = self._feedback_gradient_step(samples, with_scalars=False)
                losses.append(loss)
            # Drop the gradients so that nothing else sees them: DQN.train clips the gradient norm over all the
            # policy's parameters, and must find only the Q-network's
            optimizer.zero_grad(set_to_none=True)
            set_training_flags(policy.feedback_net, False)
        # The diagnostics cost a good part of a gradient step, and only the last ones before a log are written:
        # they are computed when the logs are (dump_logs), on the last minibatch of the last training
        self._diagnostics_batch, self._diagnostics_logged = samples, False
        updates = policy.buffer_values.get("feedback_updates") + gradient_steps
        policy.buffer_values.set("feedback_updates", updates)
        mean_loss = float(np.mean(losses))
        # Before the first learn() (e.g. pre-training on a loaded feedback buffer) there is no logger yet
        logger = getattr(self, "_logger", None)
        if logger is not None:
            logger.record("feedback/loss", mean_loss)
            logger.record("feedback/n_updates", round(updates), exclude="tensorboard")
        return mean_loss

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
                self.logger.record(f"feedback/{key}", value)  # type: ignore[attr-defined]
            self._diagnostics_logged = True
        super().dump_logs()  # type: ignore[misc]

    def _feedback_gradient_step(self, samples: FeedbackSamples, with_scalars: bool) -> tuple[float, dict[str, float]]:
        """
        One gradient step of the feedback network on a batch of feedback (``_feedback_loss``, autograd, then the
        feedback optimizer's step).

        :param samples: the batch
        :param with_scalars: whether to also compute the diagnostics to log
        :return: the loss (before the step) and the diagnostics
        """
        optimizer = self.policy.feedback_optimizer  # type: ignore[attr-defined]
        loss, scalars = self._feedback_loss(samples, with_scalars=with_scalars)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return loss.item(), scalars

    def _before_feedback_training(self) -> None:
        """What to do with the feedback network as it is before a training (it has not trained on the new labels)."""

    def _update_observation_statistics(self) -> None:
        """Give the feedback network's observation standardisation (if any) the statistics of the labelled
        observations, when there are new ones (as the network sees them: through VecNormalize if the env has one)."""
        feedback_net = self.policy.feedback_net  # type: ignore[attr-defined]
        buffer = self.feedback_buffer
        size = len(buffer)
        normalizer = getattr(feedback_net, "observation_normalizer", None)
        if normalizer is None or (size == self._statistics_size and self._statistics_buffer is buffer):
            return
        moments = self._statistics_moments if self._statistics_buffer is buffer else None
        if self._vec_normalize_env is not None or not isinstance(buffer.observations, np.ndarray):  # type: ignore[attr-defined]
            # (VecNormalize's own statistics change as it goes: all the labelled observations are normalised again)
            observations = buffer.observations[:size]
            if self._vec_normalize_env is not None:  # type: ignore[attr-defined]
                observations = self._vec_normalize_env.normalize_obs(observations)  # type: ignore[attr-defined]
            feedback_net.set_observation_statistics(observations)
            self._statistics_moments = None
        elif size > 0:
            # Running moments over the labels added since the last training (no pass over the whole buffer at every
            # training: it cost more than a gradient step at 5,000 labels)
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
        atomic_write(path, lambda file: save_to_pkl(file, self.feedback_buffer, self.verbose), suffix="pkl")  # type: ignore[attr-defined]

    def load_feedback_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """
        Load a feedback buffer saved by ``save_feedback_buffer``.

        :param path: the file (``.pkl`` is tried when the path is not found)
        """
        buffer = load_from_pkl(path, self.verbose)  # type: ignore[attr-defined]
        if not isinstance(buffer, FeedbackBuffer):
            raise TypeError(f"path: expected a saved FeedbackBuffer, got a {type(buffer).__name__}")
        buffer.device = self.device  # type: ignore[attr-defined]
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
        params = load_path_or_dict
        if not isinstance(params, dict):
            _, params, _ = load_from_zip_file(params, device=device, load_data=False)
        try:
            super().set_parameters(params, exact_match=exact_match, device=device)  # type: ignore[misc]
        except ValueError as error:
            saved = (params or {}).get("policy.optimizer", {}).get("param_groups", [{}])[0].get("params")
            policy = self.policy  # type: ignore[attr-defined]
            n_optimized = len(policy.optimizer.param_groups[0]["params"])
            if saved is None or len(saved) != len(list(policy.parameters())) or len(saved) == n_optimized:
                raise
            params = {**params, "policy.optimizer": dict(params["policy.optimizer"])}  # (not the caller's dict)  # type: ignore[index]
            groups = [dict(group) for group in params["policy.optimizer"]["param_groups"]]
            groups[0]["params"] = saved[:n_optimized]
            params["policy.optimizer"]["param_groups"] = groups
            super().set_parameters(params, exact_match=exact_match, device=device)  # type: ignore[misc]
            warnings.warn(
                f"{type(self).__name__}: the saved optimizer of the Q-network covered all the policy's parameters (as "
                f"SB3 < 2.4 made it); its state was truncated to the online network's. Save the model again to keep "
                f"it so. Original error: {error}"
            )

    def _excluded_save_params(self) -> list[str]:
        # The teacher may be a person behind a GUI; the buffer is saved on its own, like the replay buffer
        # (_statistics_size describes the buffer, which a loaded model does not have)
        return [
            *super()._excluded_save_params(),  # type: ignore[misc]
            "teacher",
            "feedback_buffer",
            "_statistics_size",
            "_statistics_buffer",
            "_statistics_moments",
            "_diagnostics_batch",
            "_diagnostics_logged",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()  # type: ignore[misc]
        return [*state_dicts, "policy.feedback_optimizer"], variables


class PolicyShapingMixin(FeedbackMixin):
    """
    Deep Policy Shaping on top of a Boltzmann-exploring algorithm: the feedback ensemble is trained with the
    consistency loss (eq. 2-3) and the policy samples from ``pi ∝ pi_R * clamp(pi_F, 0.5 - beta, 0.5 + beta)``,
    ``beta(t) = 0.5 * attenuation ** t`` (eq. 5). Takes the ``ShapingSettings`` on top of the ``FeedbackSettings``;
    its policy is a ``PolicyShapingPolicyMixin`` policy. Logs ``shaping/beta`` and ``feedback/ensemble_std``.
    """

    settings_classes: tuple[type[Settings], ...] = (ShapingSettings, FeedbackSettings)
    policy_partner: type = PolicyShapingPolicyMixin
    uncertainty_queries: bool = True
    consistency: float | str
    consistency_prior: float
    feedback_bootstrap: float
    #: With ``consistency="auto"``: the estimates of each trainer's consistency
    consistency_estimator: ConsistencyEstimator | None

    def _resolve_settings(self) -> None:
        super()._resolve_settings()
        if self.feedback_bootstrap is None:  # the views where their spread is used
            self.feedback_bootstrap = UNCERTAINTY_BOOTSTRAP if self.feedback_query == "uncertainty" else 1.0

    def _upgrade_old_model(self) -> None:
        super()._upgrade_old_model()
        self.feedback_bootstrap = 1.0  # its heads trained on every label

    def _setup_model(self) -> None:
        super()._setup_model()
        if getattr(self, "bootstrap_seed", None) is None:  # (a loaded model keeps its heads' views)
            #: The seed of the heads' views of the labels (``feedback_bootstrap``)
            self.bootstrap_seed = int(np.random.default_rng(self.seed).integers(2**62))  # type: ignore[attr-defined]
        if self.consistency == "auto" and getattr(self, "consistency_estimator", None) is None:
            self.consistency_estimator = ConsistencyEstimator(self.consistency_prior)
        elif self.consistency != "auto":
            self.consistency_estimator = None
        self._step_feedback_outputs: np.ndarray | None = None
        self._step_actions: np.ndarray | None = None
        # The buffer the estimator's pairs come from (set at its first training: a loaded model's estimator pairs
        # whatever buffer it trains on anew, and another one put in place is paired anew too)
        self._consistency_buffer: FeedbackBuffer | None = None

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        # Keep the ensemble's outputs that acting computed on this step (for the queries by uncertainty)
        policy = self.policy  # type: ignore[attr-defined]
        # (object.__setattr__: nn.Module's own costs more than a small network's layer, at every step)
        object.__setattr__(policy, "last_feedback_outputs", None)
        actions, buffer_actions = super()._sample_action(learning_starts, action_noise, n_envs)  # type: ignore[misc]
        self._step_feedback_outputs = policy.last_feedback_outputs
        self._step_actions = actions
        return actions, buffer_actions

    def query_scores(self) -> np.ndarray | None:
        """
        The disagreement of the ensemble's heads (the standard deviation of their probabilities that the action is
        optimal) on the action taken at the current step in each environment, from the forward pass that chose it;
        ``None`` when there was none (before the ensemble's first training).
        """
        outputs, actions = self._step_feedback_outputs, self._step_actions
        if outputs is None or actions is None or outputs.shape[1] < 2:
            return None
        return disagreement(outputs, actions)

    @property
    def beta(self) -> float:
        """The clamping half-width beta at the current time step."""
        return shaping_beta(self.num_timesteps, self.attenuation)  # type: ignore[attr-defined]

    def _update_schedules(self) -> None:
        super()._update_schedules()  # type: ignore[misc]
        self.policy.buffer_values.set("beta", self.beta)  # type: ignore[attr-defined]

    def _log_schedules(self) -> None:
        super()._log_schedules()  # type: ignore[misc]
        self.logger.record("shaping/beta", self.policy.buffer_values.get("beta"))  # type: ignore[attr-defined]

    def _loss_terms(
        self, samples: FeedbackSamples, n_heads: int, device: th.device
    ) -> tuple[th.Tensor | None, float | th.Tensor]:
        """The weight of each (label, head) term of the loss (``None``: all 1) and the consistency of each label."""
        # Each head learns from its own view of the labels (all of them with feedback_bootstrap = 1)
        assert samples.indices is not None and samples.trainers is not None
        weights = None
        if self.feedback_bootstrap < 1.0:
            views = bootstrap_weights(samples.indices, n_heads, self.feedback_bootstrap, self.bootstrap_seed)
            weights = th.as_tensor(views, device=device)
        estimator = self.consistency_estimator
        consistency: float | th.Tensor = self.consistency  # type: ignore[assignment]
        if estimator is not None:
            consistency = th.as_tensor(estimator.loss_consistency(samples.trainers), device=device).view(-1, 1)
        return weights, consistency

    def _feedback_loss(self, samples: FeedbackSamples, with_scalars: bool = False) -> tuple[th.Tensor, dict[str, float]]:
        logits = self.policy.feedback_net(samples.observations)  # type: ignore[attr-defined]
        labelled_logits = logits.gather(2, labelled_index(samples.actions, logits.shape[1])).squeeze(2)
        weights, consistency = self._loss_terms(samples, logits.shape[1], logits.device)
        loss = consistency_loss(labelled_logits, samples.labels.view(-1, 1), consistency, weights)
        return loss, (self._feedback_scalars(labelled_logits.detach(), samples) if with_scalars else {})

    def _feedback_gradient_step(self, samples: FeedbackSamples, with_scalars: bool) -> tuple[float, dict[str, float]]:
        # The ensemble's gradients written out (common.backprop) where it can: the same loss and gradients as
        # autograd's, for less than half the cost of a step on a CPU; the step is the feedback optimizer's
        feedback_net = self.policy.feedback_net  # type: ignore[attr-defined]
        backprop = feedback_net.manual_backprop()
        if backprop is None or getattr(self._feedback_loss, "__func__", None) is not PolicyShapingMixin._feedback_loss:
            return super()._feedback_gradient_step(samples, with_scalars)
        optimizer = self.policy.feedback_optimizer  # type: ignore[attr-defined]
        with th.no_grad():
            logits = backprop.forward(feedback_net.extract_features(samples.observations, feedback_net.features_extractor))
            index = labelled_index(samples.actions, logits.shape[1])
            labelled_logits = logits.gather(2, index).squeeze(2)
            weights, consistency = self._loss_terms(samples, logits.shape[1], logits.device)
            labels = samples.labels.view(-1, 1)
            loss = consistency_loss(labelled_logits, labels, consistency, weights)
            # (the loss is the mean of -weight * log-likelihood: its derivative with respect to each term's logit)
            grad = consistency_log_likelihood_grad(labelled_logits, labels, consistency)
            if weights is not None:
                grad = grad * weights
            grad_logits = th.zeros_like(logits).scatter_(2, index, grad.mul_(-1.0 / grad.numel()).unsqueeze(2))
            backprop.backward(grad_logits)  # (it replaces every parameter's .grad: no zero_grad needed)
        optimizer.step()
        return loss.item(), (self._feedback_scalars(labelled_logits, samples) if with_scalars else {})

    def _feedback_scalars(self, labelled_logits: th.Tensor, samples: FeedbackSamples) -> dict[str, float]:
        """The diagnostics of a training: the heads' spread and the ensemble's accuracy on the labelled pairs."""
        # In NumPy: a handful of small NumPy operations cost less than their torch twins on a CPU
        head_probs = head_probabilities(labelled_logits.cpu().numpy())
        labels = samples.labels.cpu().numpy().reshape(-1)
        ensemble_std = float(head_probs.std(axis=1, ddof=1).mean()) if head_probs.shape[1] > 1 else 0.0
        accuracy = (ensemble_mean(head_probs) > 0.5) == (labels > 0.5)
        scalars = {"ensemble_std": ensemble_std, "label_accuracy": float(accuracy.mean())}
        if self.consistency_estimator is not None:
            scalars.update(self._consistency_scalars(self.consistency_estimator))
        return scalars

    def _before_feedback_training(self) -> None:
        estimator = self.consistency_estimator
        if estimator is None:
            return
        buffer = self.feedback_buffer
        if buffer is not self._consistency_buffer or len(estimator) > len(buffer):  # another buffer was put in place
            estimator.reset()
            self._consistency_buffer = buffer
        size = len(buffer)
        if len(estimator) == size:
            return
        # Pair the new labels with the earlier ones on nearly the same observation, then EM over every pair
        estimator.add_labels(buffer.flat_observations(), buffer.actions[:size], buffer.labels[:size], buffer.trainers[:size])
        estimator.update()
        # (at the training that moved the estimates, whether or not logs are written)
        self._warn_of_unreliable_trainers(estimator)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_step_feedback_outputs", "_step_actions", "_consistency_buffer"]

    def _warn_of_unreliable_trainers(self, estimator: ConsistencyEstimator) -> None:
        """Say (a warning, and the log) when a trainer's estimated consistency falls below 0.5, once per trainer."""
        for message in estimator.check_better_than_chance(self.feedback_buffer.trainer_names):
            logger = getattr(self, "_logger", None)
            if logger is not None:
                logger.log(message)

    def _consistency_scalars(self, estimator: ConsistencyEstimator) -> dict[str, float]:
        names = self.feedback_buffer.trainer_names
        scalars = {"consistency": estimator.pooled_estimate()}
        if len(names) > 1:
            scalars.update({f"consistency/{name}": value for name, value in self.consistency_estimates().items()})
        return scalars

    def consistency_estimates(self) -> dict[str, float]:
        """
        With ``consistency="auto"``: the current estimate of each trainer's consistency, by name (the prior for a
        trainer with no label yet).
        """
        if self.consistency_estimator is None:
            raise ValueError(f"consistency_estimates: consistency is {self.consistency!r}, not 'auto'")
        names = self.feedback_buffer.trainer_names
        estimates = self.consistency_estimator.estimates(len(names))
        return {name: float(estimates[index]) for index, name in enumerate(names)}
