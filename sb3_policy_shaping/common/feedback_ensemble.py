"""
The feedback networks: a shared base with several sigmoid heads (a "TreeNet" ensemble, section 3.2), reading the
observation (``representation="raw"``), the observation through a base also trained on transitions without labels
(``"dynamics"``, with a ``DynamicsModel``) or the Q-network's last hidden layer (``"q_features"``).
"""

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn

from sb3_policy_shaping.common.torch_layers import MultiHeadLinear, ObservationNormalizer
from sb3_policy_shaping.numpy_twin import NumpyTwin, TwinnableNetwork

#: The hidden layer of the dynamics model's two heads (forward and inverse)
DYNAMICS_HIDDEN = 64


class DynamicsModel(nn.Module):
    """
    What the base of ``representation="dynamics"`` learns without labels, from transitions (s, a, s'): a forward
    head predicts the change of the (standardised) observation ``s' - s`` from the embedding of ``s`` and the action,
    an inverse head the action from the embeddings of ``s`` and ``s'`` (in the spirit of REED, Metcalf et al. 2024:
    an embedding that knows what each action does, before any label says which one is right).

    :param embedding_dim: size of the base's output
    :param observation_dim: size of the flat observation
    :param n_actions: number of actions
    :param activation_fn: activation function
    """

    def __init__(self, embedding_dim: int, observation_dim: int, n_actions: int, activation_fn: type[nn.Module]) -> None:
        super().__init__()
        self.n_actions = n_actions
        hidden = [DYNAMICS_HIDDEN]
        self.forward_head = nn.Sequential(*create_mlp(embedding_dim + n_actions, observation_dim, hidden, activation_fn))
        self.inverse_head = nn.Sequential(*create_mlp(2 * embedding_dim, n_actions, hidden, activation_fn))

    def loss(self, embedding: th.Tensor, next_embedding: th.Tensor, change: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        The forward head's mean squared error plus the inverse head's cross-entropy on a batch of transitions.

        :param embedding: the base's output on the observations
        :param next_embedding: its output on the next observations
        :param change: the change of the standardised observation (the forward head's target)
        :param actions: the actions, shape (batch,) or (batch, 1)
        """
        actions = actions.long().view(-1)
        one_hot = F.one_hot(actions, self.n_actions).to(embedding.dtype)
        predicted_change = self.forward_head(th.cat([embedding, one_hot], dim=1))
        action_logits = self.inverse_head(th.cat([embedding, next_embedding], dim=1))
        return F.mse_loss(predicted_change, change) + F.cross_entropy(action_logits, actions)


class FeedbackEnsemble(BaseModel):
    """
    The feedback network of Deep Policy Shaping: P(a is optimal | s) for every discrete action, from ``n_heads``
    sigmoid heads on one shared base. The mean over the heads is what shapes the policy; their spread measures
    how uncertain the network is.

    :param observation_space: observation space
    :param action_space: ``Discrete`` action space
    :param features_extractor: the features extractor (of the same kind as the policy's, but its own instance)
    :param features_dim: number of features it outputs
    :param n_heads: number of heads of the ensemble (>= 1)
    :param net_arch: layer sizes of the shared base (after the features extractor)
    :param head_arch: hidden layer sizes of each head before its output layer (default none: linear heads)
    :param activation_fn: activation function
    :param normalize_images: whether to divide images by 255
    :param normalize_observations: whether to standardise flat observations (``Box`` spaces with a
        ``FlattenExtractor``) feature by feature, with statistics set by ``set_observation_statistics``
        (from the labelled observations); other observations are left as they are
    :param representation: what the base reads: ``"raw"`` (the observation's features), ``"dynamics"`` (the same,
        with a ``DynamicsModel`` to train the base on transitions: ``representation_loss``; flat ``Box`` observations
        only) or ``"q_features"`` (the last hidden layer of ``q_network``, detached: no gradient reaches it)
    :param q_network: with ``"q_features"``: the Q-network as its NumPy twin takes it (features extractor,
        observation space, layers), whose layers but the last give the features; not a submodule (its parameters
        stay the Q-network's)
    """

    action_space: spaces.Discrete
    features_extractor: BaseFeaturesExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        n_heads: int = 5,
        net_arch: list[int] | None = None,
        head_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        normalize_observations: bool = True,
        representation: str = "raw",
        q_network: TwinnableNetwork | None = None,
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        if n_heads < 1:
            raise ValueError(f"n_heads (the ensemble size) must be >= 1, got {n_heads}")
        self.n_heads = n_heads
        self.net_arch = [64, 64] if net_arch is None else list(net_arch)
        self.head_arch = [] if head_arch is None else list(head_arch)
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.n_actions = int(action_space.n)
        self.normalize_observations = normalize_observations
        # Flat observations (features = the flattened observation) mix scales, e.g. angles and velocities
        # (not images: SB3 divides them by 255 before the network, and their pixels need no standardisation)
        flat = (
            isinstance(features_extractor, FlattenExtractor)
            and isinstance(observation_space, spaces.Box)
            and not is_image_space(observation_space, check_channels=False)
        )
        self.representation = representation
        # (a plain list: not registered, so neither this network's optimizer nor its state_dict holds the Q-network)
        self._q_layers: list[nn.Module] = []
        self._q_extractor: BaseFeaturesExtractor | None = None
        if representation == "q_features":
            if q_network is None:
                raise ValueError("representation: 'q_features' needs the q_network")
            self._q_extractor, _, q_layers = q_network
            self._q_layers = list(q_layers)[:-1]
            linear = [layer for layer in self._q_layers if isinstance(layer, nn.Linear)]
            features_dim = linear[-1].out_features if linear else self._q_extractor.features_dim
            flat = False  # (learnt features: nothing to standardise)
        elif representation == "dynamics" and not flat:
            raise ValueError(
                "feedback_representation: 'dynamics' predicts the change of a flat observation, which needs a Box "
                f"observation space that is not an image and the default features extractor, got {observation_space} "
                f"and {type(features_extractor).__name__}; use 'raw' or 'q_features'"
            )
        elif representation not in ("raw", "dynamics"):
            raise ValueError(f"representation must be 'raw', 'dynamics' or 'q_features', got {representation!r}")
        self.observation_normalizer = ObservationNormalizer(features_dim) if normalize_observations and flat else None
        self.base = nn.Sequential(*create_mlp(features_dim, -1, self.net_arch, activation_fn))
        base_dim = self.net_arch[-1] if self.net_arch else features_dim
        # The first layer of the heads reads the shared base: one wide linear layer serves all heads at once
        sizes = [*self.head_arch, self.n_actions]
        layers: list[nn.Module] = [nn.Linear(base_dim, n_heads * sizes[0]), nn.Unflatten(1, (n_heads, sizes[0]))]
        for in_size, out_size in zip(sizes[:-1], sizes[1:]):
            layers += [activation_fn(), MultiHeadLinear(n_heads, in_size, out_size)]
        self.heads = nn.Sequential(*layers)
        self.dynamics = (
            DynamicsModel(base_dim, features_dim, self.n_actions, activation_fn) if representation == "dynamics" else None
        )
        # Called through .forward(): the module-call machinery costs more than these small layers on a CPU
        normalizer = [] if self.observation_normalizer is None else [self.observation_normalizer]
        self._encoder_layers = [*normalizer, *self.base]
        self._layers = [*self._encoder_layers, *self.heads]
        #: ``forward`` computed with NumPy, for acting: ``numpy_twin(observations)`` gives the logits (float32), or
        #: ``None`` when the network has no twin (not a flat Box observation, or not on the CPU)
        self.numpy_twin = NumpyTwin(self._twin_network)

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: a batch of observations
        :return: the logits of every head, shape (batch, n_heads, n_actions)
        """
        x = self.encode(obs)
        for layer in self.heads:
            x = layer.forward(x)
        return x

    def encode(self, obs: PyTorchObs) -> th.Tensor:
        """The base's output (what the heads read), shape (batch, base size)."""
        x = self._input_features(obs)
        for layer in self._encoder_layers:
            x = layer.forward(x)
        return x

    def _input_features(self, obs: PyTorchObs) -> th.Tensor:
        if self._q_extractor is None:
            return self.extract_features(obs, self.features_extractor)
        with th.no_grad():
            x = self.extract_features(obs, self._q_extractor)
            for layer in self._q_layers:
                x = layer.forward(x)
        return x

    def representation_loss(self, obs: th.Tensor, next_obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        With ``representation="dynamics"``: the ``DynamicsModel``'s loss on a batch of transitions, whose gradient
        trains the base (and the observation standardisation's statistics stay those of the labels).

        :param obs: the observations
        :param next_obs: the observations that followed
        :param actions: the actions taken
        """
        if self.dynamics is None:
            raise ValueError(f"representation_loss: the representation is {self.representation!r}, not 'dynamics'")
        features, next_features = self._input_features(obs), self._input_features(next_obs)
        if self.observation_normalizer is not None:
            features, next_features = self.observation_normalizer(features), self.observation_normalizer(next_features)
        embedding, next_embedding = self.base(features), self.base(next_features)
        return self.dynamics.loss(embedding, next_embedding, (next_features - features).detach(), actions)

    def set_observation_statistics(self, observations: np.ndarray) -> None:
        """
        Set the statistics of the observation standardisation (if any) from a batch of observations.

        :param observations: shape ``(n, *observation_shape)``, as the network receives them
        """
        if self.observation_normalizer is not None:
            self.observation_normalizer.set_statistics(observations)

    def _twin_network(self) -> TwinnableNetwork:
        if self._q_extractor is not None:
            return self._q_extractor, self.observation_space, [*self._q_layers, *self._layers]
        return self.features_extractor, self.observation_space, self._layers

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                features_extractor=self.features_extractor,
                features_dim=self.features_dim,
                n_heads=self.n_heads,
                net_arch=self.net_arch,
                head_arch=self.head_arch,
                activation_fn=self.activation_fn,
                normalize_observations=self.normalize_observations,
                representation=self.representation,
            )
        )
        return data
