"""
What Deep Policy Shaping adds to a Boltzmann-exploring algorithm (``PolicyShapingDQN``, ``PolicyShapingQRDQN``):
the training of the feedback ensemble with the consistency loss (eq. 2-3), and acting from the shaped policy
``pi ∝ softmax(Q / T) * clamp(pi_F, 0.5 - beta, 0.5 + beta)``, ``beta(t) = 0.5 * attenuation ** t`` (eq. 5).
The algorithm side is ``PolicyShapingMixin``, the policy side ``PolicyShapingPolicyMixin``.
"""

from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import ReplayBufferSamples, Schedule

from sb3_policy_shaping.common.bootstrap import UNCERTAINTY_BOOTSTRAP, bootstrap_weights
from sb3_policy_shaping.common.consistency import ConsistencyEstimator
from sb3_policy_shaping.common.feedback import FeedbackMixin, FeedbackNetPolicyMixin
from sb3_policy_shaping.common.feedback_buffer import FeedbackBuffer, FeedbackSamples, relative_weights
from sb3_policy_shaping.common.feedback_ensemble import FeedbackEnsemble
from sb3_policy_shaping.common.feedback_settings import FeedbackSettings, ShapingSettings
from sb3_policy_shaping.common.policies import ActingObs
from sb3_policy_shaping.common.queries import disagreement
from sb3_policy_shaping.common.shaping import (
    consistency_log_likelihood,
    consistency_loss,
    ensemble_mean,
    feedback_log_probs,
    head_probabilities,
    shaped_logits_np,
    shaping_beta,
)
from sb3_policy_shaping.teachers.base import Teacher


class PolicyShapingPolicyMixin(FeedbackNetPolicyMixin):
    """
    Deep Policy Shaping on a Boltzmann policy (eq. 5): ``pi ∝ softmax(Q / T) * clamp(pi_F, 0.5 - beta, 0.5 + beta)``
    with pi_F the mean of a ``FeedbackEnsemble``. Until the ensemble has been trained, pi_F is uniform and the
    policy is the Boltzmann policy. ``beta`` is a buffer set by the algorithm from its schedule.

    :param n_feedback_heads: size of the ensemble (number of heads)
    :param feedback_head_arch: hidden layer sizes of each head
    :param kwargs: the parameters of ``FeedbackNetPolicyMixin`` and of the Q-value policy
    """

    beta: th.Tensor
    #: The ensemble's outputs of the last forward pass of acting (for the queries by uncertainty)
    last_feedback_outputs: np.ndarray | None = None

    def __init__(
        self,
        *args: Any,
        n_feedback_heads: int = ShapingSettings.n_feedback_heads,
        feedback_head_arch: list[int] | None = ShapingSettings.feedback_head_arch,
        **kwargs: Any,
    ) -> None:
        self.n_feedback_heads = n_feedback_heads
        self.feedback_head_arch = [] if feedback_head_arch is None else list(feedback_head_arch)
        super().__init__(*args, **kwargs)

    def make_feedback_net(self) -> FeedbackEnsemble:
        return self._make_feedback_ensemble(self.n_feedback_heads, self.feedback_head_arch)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.register_buffer("beta", th.tensor(0.5, device=self.device))

    def feedback_log_probs(self, obs: ActingObs) -> np.ndarray | None:
        """
        Log of pi_F, the ensemble's mean probability that each action is optimal (float64 NumPy array, batch x
        n_actions); ``None`` before any feedback.
        """
        if not self.has_feedback:
            return None
        outputs = self.feedback_outputs_numpy(obs)
        # (object.__setattr__: nn.Module's own costs more than a small layer, at every step)
        object.__setattr__(self, "last_feedback_outputs", outputs)
        return feedback_log_probs(outputs)

    def action_logits(self, obs: ActingObs) -> np.ndarray:
        return shaped_logits_np(
            self.q_values_numpy(obs),
            self.feedback_log_probs(obs),
            self.buffer_values.get("temperature"),
            self.buffer_values.get("beta"),
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(n_feedback_heads=self.n_feedback_heads, feedback_head_arch=self.feedback_head_arch)
        return data


def labelled_index(actions: th.Tensor, n_heads: int) -> th.Tensor:
    """The index of each labelled action in the feedback network's outputs (batch, n_heads, n_actions), for gather(2)."""
    return actions.long().view(-1, 1, 1).expand(-1, n_heads, 1)


class PolicyShapingMixin(FeedbackMixin):
    """
    Deep Policy Shaping on top of a Boltzmann-exploring algorithm: the feedback ensemble is trained with the
    consistency loss (eq. 2-3) and the policy samples from ``pi ∝ pi_R * clamp(pi_F, 0.5 - beta, 0.5 + beta)``,
    ``beta(t) = 0.5 * attenuation ** t`` (eq. 5). Takes the ``ShapingSettings`` on top of the ``FeedbackSettings``;
    its policy is a ``PolicyShapingPolicyMixin`` policy. Logs ``shaping/beta`` and ``feedback/ensemble_std``.
    """

    policy: PolicyShapingPolicyMixin
    policy_partner: type = PolicyShapingPolicyMixin
    uncertainty_queries: bool = True
    consistency: float | str
    consistency_prior: float
    feedback_bootstrap: float
    feedback_pseudo_labels: float | None
    feedback_positive_others_weight: float
    feedback_pseudo_label_weight: float
    #: The seed of the heads' views of the labels (``feedback_bootstrap``)
    bootstrap_seed: int
    #: With ``consistency="auto"``: the estimates of each trainer's consistency
    consistency_estimator: ConsistencyEstimator | None

    def _init_shaping(
        self,
        teacher: Teacher | Any | None,
        policy_kwargs: dict[str, Any] | None,
        feedback: FeedbackSettings,
        shaping: ShapingSettings,
    ) -> dict[str, Any]:
        """
        ``_init_feedback`` with the settings of the ensemble, whose bootstrap's default depends on the queries.

        :return: the ``policy_kwargs`` to give the parent
        """
        policy_kwargs = self._init_feedback(teacher, policy_kwargs, feedback, shaping)
        if shaping.feedback_bootstrap is None:  # the views where their spread is used
            self.feedback_bootstrap = UNCERTAINTY_BOOTSTRAP if self.feedback_query == "uncertainty" else 1.0
        return policy_kwargs

    def _setup_model(self) -> None:
        super()._setup_model()
        if getattr(self, "bootstrap_seed", None) is None:  # (a loaded model keeps its heads' views)
            self.bootstrap_seed = int(np.random.default_rng(self.seed).integers(2**62))
        if self.consistency == "auto" and getattr(self, "consistency_estimator", None) is None:
            self.consistency_estimator = ConsistencyEstimator(self.consistency_prior)
        elif self.consistency != "auto":
            self.consistency_estimator = None
        self._step_feedback_outputs: np.ndarray | None = None
        self._step_actions: np.ndarray | None = None
        # The buffer the estimator's pairs come from (set at its first training: a loaded model's estimator pairs
        # whatever buffer it trains on anew, and another one put in place is paired anew too)
        self._consistency_buffer: FeedbackBuffer | None = None
        self._consistency_relabelled = 0  # (the buffer's relabelled count the estimates were made at)

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        # Keep the ensemble's outputs that acting computed on this step (for the queries by uncertainty)
        policy = self.policy
        object.__setattr__(policy, "last_feedback_outputs", None)
        actions, buffer_actions = super()._sample_action(learning_starts, action_noise, n_envs)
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
        return float(shaping_beta(self.num_timesteps, self.attenuation))

    def _update_schedules(self) -> None:
        super()._update_schedules()
        self.policy.buffer_values.set("beta", self.beta)

    def _log_schedules(self) -> None:
        super()._log_schedules()
        self.logger.record("shaping/beta", self.policy.buffer_values.get("beta"))

    def _feedback_loss(self, samples: FeedbackSamples, with_scalars: bool = False) -> tuple[th.Tensor, dict[str, float]]:
        logits = self.policy.feedback_net(samples.observations)
        n_heads = logits.shape[1]
        labelled_logits = logits.gather(2, labelled_index(samples.actions, n_heads)).squeeze(2)
        # Each head learns from its own view of the labels (all of them with feedback_bootstrap = 1)
        assert samples.indices is not None and samples.trainers is not None
        weights = None
        if self.feedback_bootstrap < 1.0:
            views = bootstrap_weights(samples.indices, n_heads, self.feedback_bootstrap, self.bootstrap_seed)
            weights = th.as_tensor(views, device=logits.device)
        estimator = self.consistency_estimator
        consistency: float | th.Tensor
        if estimator is not None:
            consistency = th.as_tensor(estimator.loss_consistency(samples.trainers), device=logits.device).view(-1, 1)
        else:
            assert not isinstance(self.consistency, str)
            consistency = self.consistency
        label_weights = relative_weights(samples.weights)  # (a press credited to several frames: see FeedbackBuffer.add)
        if label_weights is not None:
            weights = label_weights.view(-1, 1) if weights is None else weights * label_weights.view(-1, 1)
        loss = consistency_loss(labelled_logits, samples.labels.view(-1, 1), consistency, weights)
        if self.feedback_positive_others_weight > 0.0:
            loss = loss + self._positive_others_loss(logits, samples, consistency, weights)
        return loss, (self._feedback_scalars(labelled_logits.detach(), samples) if with_scalars else {})

    def _positive_others_loss(
        self, logits: th.Tensor, samples: FeedbackSamples, consistency: float | th.Tensor, weights: th.Tensor | None
    ) -> th.Tensor:
        """
        ``feedback_positive_others_weight``: each label "optimal" also labels every other action of its observation
        "not optimal", at that weight (summed over the actions, averaged over the batch as the labels' loss is).

        :param logits: the ensemble's logits on the batch, (batch, n_heads, n_actions)
        :param samples: the batch
        :param consistency: the labels' consistency (one value, or one per label: shape (batch, 1))
        :param weights: the labels' weights in the labels' loss, (batch, n_heads) or (batch, 1), or ``None``
        """
        n_actions = logits.shape[2]
        positive = (samples.labels.view(-1) > 0.5).to(logits.dtype)
        others = 1.0 - F.one_hot(samples.actions.long().view(-1), n_actions).to(logits.dtype)
        mask = (positive.view(-1, 1) * others).unsqueeze(1)  # (batch, 1, n_actions)
        if weights is not None:
            mask = mask * weights.unsqueeze(2)
        if isinstance(consistency, th.Tensor):
            consistency = consistency.unsqueeze(2)
        log_likelihood = consistency_log_likelihood(logits, th.zeros((), dtype=logits.dtype), consistency)
        return -self.feedback_positive_others_weight * (log_likelihood * mask).sum(dim=2).mean()

    def _learns_from_unlabelled(self) -> bool:
        return self.feedback_pseudo_labels is not None or super()._learns_from_unlabelled()

    def _unlabelled_loss(self, transitions: ReplayBufferSamples) -> tuple[th.Tensor, dict[str, float]]:
        loss, scalars = super()._unlabelled_loss(transitions)
        threshold = self.feedback_pseudo_labels
        if threshold is None:
            return loss, scalars
        logits = self.policy.feedback_net(transitions.observations)
        labelled_logits = logits.gather(2, labelled_index(transitions.actions, logits.shape[1])).squeeze(2)
        with th.no_grad():
            probabilities = th.sigmoid(labelled_logits)
            optimal = (probabilities > threshold).all(dim=1, keepdim=True)
            not_optimal = (probabilities < 1.0 - threshold).all(dim=1, keepdim=True)
            confident = (optimal | not_optimal).to(labelled_logits.dtype)
        # Every head learns the pseudo-label on which all of them agree; the others count 0 (a mean over the batch)
        pseudo_loss = consistency_loss(labelled_logits, optimal.to(labelled_logits.dtype), 1.0, confident)
        scalars["pseudo_label_rate"] = confident.mean().item()
        return loss + self.feedback_pseudo_label_weight * pseudo_loss, scalars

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
        replaced = buffer.relabelled != self._consistency_relabelled  # a label was given again
        if buffer is not self._consistency_buffer or len(estimator) > len(buffer) or replaced:  # (or another buffer)
            estimator.reset()
            self._consistency_buffer = buffer
            self._consistency_relabelled = buffer.relabelled
        size = len(buffer)
        if len(estimator) == size:
            return
        # Pair the new labels with the earlier ones on nearly the same observation, then EM over every pair
        estimator.add_labels(buffer.flat_observations(), buffer.actions[:size], buffer.labels[:size], buffer.trainers[:size])
        estimator.update()
        # (at the training that moved the estimates, whether or not logs are written)
        self._warn_of_unreliable_trainers(estimator)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "_step_feedback_outputs",
            "_step_actions",
            "_consistency_buffer",
            "_consistency_relabelled",
        ]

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
