"""Policy mixins: Boltzmann sampling over Q-values and the feedback ensemble that shapes it."""

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.utils import is_vectorized_observation, obs_as_tensor

from sb3_policy_shaping.common.feedback_ensemble import FeedbackEnsemble
from sb3_policy_shaping.common.feedback_settings import FeedbackSettings
from sb3_policy_shaping.common.shaping import _log_softmax, boltzmann_logits_np, sample_from_logits
from sb3_policy_shaping.numpy_twin import BufferValues, NumpyTwin, TwinnableNetwork

#: What acting takes: SB3's observations as tensors, or a NumPy batch (``predict``'s path to the NumPy twins)
ActingObs = PyTorchObs | np.ndarray

if TYPE_CHECKING:  # the type checker sees what the policy mixins are mixed into; at run time they are plain mixins
    from stable_baselines3.common.policies import BasePolicy
    from torch import nn

    class _PolicyMixedInto(BasePolicy):
        """What the policy mixins are mixed into: a Q-value policy (SB3's ``DQNPolicy``, sb3-contrib's ``QRDQNPolicy``)."""

        activation_fn: type[nn.Module]

        def _build(self, lr_schedule: Schedule) -> None: ...
else:
    _PolicyMixedInto = object


class NatureCnnDefault(_PolicyMixedInto):
    """Policy mixin: ``NatureCNN`` as the default features extractor (SB3's ``CnnPolicy``), for image observations."""

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN, **kwargs: Any) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class CombinedExtractorDefault(_PolicyMixedInto):
    """Policy mixin: ``CombinedExtractor`` as the default features extractor (SB3's ``MultiInputPolicy``), for
    ``Dict`` observations."""

    def __init__(
        self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor, **kwargs: Any
    ) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


def make_adam(params: Iterable[th.nn.Parameter], learning_rate: float, **kwargs: Any) -> th.optim.Adam:
    """
    Adam over ``params``, fused where torch can (much cheaper for small networks on a CPU).

    :param params: the parameters to optimise
    :param learning_rate: the learning rate
    :param kwargs: Adam's other keyword arguments (``weight_decay``, ``betas``, ...)
    """
    params = list(params)
    try:
        return th.optim.Adam(params, lr=learning_rate, fused=True, **kwargs)
    except (RuntimeError, TypeError, ValueError):
        return th.optim.Adam(params, lr=learning_rate, **kwargs)


def set_training_flags(module: th.nn.Module, mode: bool) -> None:
    """
    ``module.train(mode)``, without ``nn.Module.__setattr__``, which makes ``train()`` cost more than a small
    network's forward pass on a CPU (SB3 switches the mode at every ``predict`` and every ``train``). A module
    with its own ``train()`` gets it called.
    """
    # (A TorchScript module keeps its flag on the C++ side, through its own __setattr__)
    if type(module).train is not th.nn.Module.train or type(module).__setattr__ is not th.nn.Module.__setattr__:
        module.train(mode)
        return
    module.__dict__["training"] = mode
    for child in module._modules.values():
        if child is not None:
            set_training_flags(child, mode)


def check_policy_partners(algorithm: Any) -> None:
    """
    Raise a ``ValueError`` naming ``policy`` if the algorithm's policy class lacks a policy mixin that one of the
    algorithm's classes needs (its ``policy_partner``: e.g. ``PolicyShapingMixin`` needs a
    ``PolicyShapingPolicyMixin``). The most specific need is named first.

    :param algorithm: the algorithm, after ``BaseAlgorithm.__init__`` (which sets ``policy_class``)
    """
    policy_class = algorithm.policy_class
    for klass in type(algorithm).__mro__:
        partner = vars(klass).get("policy_partner")
        if partner is None or (isinstance(policy_class, type) and issubclass(policy_class, partner)):
            continue
        aliases = ", ".join(getattr(algorithm, "policy_aliases", {})) or "its own policies"
        name = getattr(policy_class, "__name__", repr(policy_class))
        raise ValueError(
            f"policy: {type(algorithm).__name__} needs a policy derived from {partner.__name__} ({aliases}, or a "
            f"subclass of them), got {name}"
        )


def policy_aliases_of(mlp_policy: type, cnn_policy: type, multi_input_policy: type) -> dict[str, type]:
    """An algorithm's ``policy_aliases``: the policies it knows by SB3's names."""
    return {"MlpPolicy": mlp_policy, "CnnPolicy": cnn_policy, "MultiInputPolicy": multi_input_policy}


class BoltzmannPolicyMixin(_PolicyMixedInto):
    """
    Makes a Q-value policy (SB3's ``DQNPolicy``, sb3-contrib's ``QRDQNPolicy``) act by Boltzmann exploration:
    ``predict(deterministic=False)`` samples from ``softmax(Q / T)``, ``deterministic=True`` takes the mode.

    The temperature is a buffer of the policy, so that ``policy.save()`` keeps it; the algorithm sets it at every
    step from its schedule. Subclasses define ``q_values(obs)``.
    """

    temperature: th.Tensor

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.register_buffer("temperature", th.tensor(1.0, device=self.device))
        self._q_twin = NumpyTwin(self._q_value_network)
        #: The 0-d buffers' values (temperature, and those of subclasses), read and set cheaply at every step
        self.buffer_values = BufferValues(self)

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the policy in training or evaluation mode (as SB3's, with a cheaper walk over the modules).

        :param mode: True for training mode
        """
        set_training_flags(self, mode)

    def q_values(self, obs: PyTorchObs) -> th.Tensor:
        """Q-values of every action, shape (batch, n_actions)."""
        raise NotImplementedError

    def _q_value_network(self) -> TwinnableNetwork | None:
        """
        The network of the Q-values, for their NumPy twin: features extractor, observation space, layers after the
        extractor (``None``: no twin, ``q_values`` is always used).
        """
        return None

    def _q_values_from_twin(self, outputs: np.ndarray) -> np.ndarray:
        """Q-values from the outputs of the NumPy twin of ``_q_value_network`` (the identity for a Q-network)."""
        return outputs

    def q_values_numpy(self, obs: ActingObs) -> np.ndarray:
        """``q_values`` as a float64 NumPy array, computed with NumPy when the Q-network is a CPU MLP."""
        outputs = self._q_twin(obs)
        if outputs is not None:
            return self._q_values_from_twin(outputs.astype(np.float64))
        if isinstance(obs, np.ndarray):
            obs = obs_as_tensor(obs, self.device)
        with th.no_grad():
            return self.q_values(obs).cpu().numpy().astype(np.float64)

    def action_logits(self, obs: ActingObs) -> np.ndarray:
        """
        Unnormalised log-probabilities of the policy's action distribution, a float64 NumPy array (batch, n_actions).
        (Action selection runs in NumPy: on a CPU, a few small NumPy operations cost less than their torch twins.)
        """
        return boltzmann_logits_np(self.q_values_numpy(obs), self.buffer_values.get("temperature"))

    def action_log_probs(self, obs: ActingObs) -> np.ndarray:
        """Log-probabilities of the policy's action distribution, a float64 NumPy array (batch, n_actions)."""
        return _log_softmax(self.action_logits(obs))

    def _predict(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # A CPU tensor: BasePolicy.predict moves it to NumPy at once
        return th.from_numpy(self._actions(obs, deterministic))

    def _actions(self, obs: ActingObs, deterministic: bool) -> np.ndarray:
        """The actions for a batch of observations: the mode of the policy's distribution, or a draw from it."""
        logits = self.action_logits(obs)
        return logits.argmax(axis=1) if deterministic else sample_from_logits(logits)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        The policy's action, as SB3's ``BasePolicy.predict``. A NumPy observation goes straight to the networks'
        NumPy twins when they have them (flat ``Box`` observations on the CPU), without the round trip through a
        tensor (which costs more than these small networks); anything else takes SB3's path.

        :param observation: the input observation
        :param state: unused (no recurrent policies)
        :param episode_start: unused
        :param deterministic: whether to take the most probable action
        :return: the action and the state (``None``)
        """
        if not isinstance(observation, np.ndarray) or not self._acts_in_numpy():
            return super().predict(observation, state, episode_start, deterministic)
        if self.training:
            self.set_training_mode(False)
        vectorized = is_vectorized_observation(observation, self.observation_space)
        actions = self._actions(observation.reshape((-1, *(self.observation_space.shape or ()))), deterministic)
        return (actions if vectorized else actions.squeeze(axis=0)), None

    def _acts_in_numpy(self) -> bool:
        """Whether the Q-network has a NumPy twin now (the feedback networks take NumPy observations either way)."""
        return self._q_twin.available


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
        **kwargs: Any,
    ) -> None:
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
        )
        return data
