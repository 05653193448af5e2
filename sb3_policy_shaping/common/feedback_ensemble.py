"""The feedback networks: a shared base with several sigmoid heads (a "TreeNet" ensemble, section 3.2)."""

import math
from collections.abc import Callable

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn


class MultiHeadLinear(nn.Module):
    """
    ``n_heads`` independent linear layers applied at once.

    Input of shape (batch, in_features) is shared by all heads; input of shape (batch, n_heads, in_features) gives
    each head its own. Output: (batch, n_heads, out_features).

    :param n_heads: number of heads
    :param in_features: size of each input sample
    :param out_features: size of each output sample
    """

    def __init__(self, n_heads: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n_heads, self.in_features, self.out_features = n_heads, in_features, out_features
        self.weight = nn.Parameter(th.empty(n_heads, in_features, out_features))
        self.bias = nn.Parameter(th.empty(n_heads, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # The same initialisation as nn.Linear, for each head independently
        bound = 1.0 / math.sqrt(self.in_features) if self.in_features > 0 else 0.0
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: th.Tensor) -> th.Tensor:
        if x.dim() == 2:
            x = x.unsqueeze(1).expand(-1, self.n_heads, -1)
        # (heads, batch, in) @ (heads, in, out) -> (batch, heads, out)
        return th.baddbmm(self.bias.unsqueeze(1), x.transpose(0, 1), self.weight).transpose(0, 1)

    def extra_repr(self) -> str:
        return f"n_heads={self.n_heads}, in_features={self.in_features}, out_features={self.out_features}"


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
    """

    action_space: spaces.Discrete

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
        self.base = nn.Sequential(*create_mlp(features_dim, -1, self.net_arch, activation_fn))
        base_dim = self.net_arch[-1] if self.net_arch else features_dim
        # The first layer of the heads reads the shared base: one wide linear layer serves all heads at once
        sizes = [*self.head_arch, self.n_actions]
        layers: list[nn.Module] = [nn.Linear(base_dim, n_heads * sizes[0]), nn.Unflatten(1, (n_heads, sizes[0]))]
        for in_size, out_size in zip(sizes[:-1], sizes[1:]):
            layers += [activation_fn(), MultiHeadLinear(n_heads, in_size, out_size)]
        self.heads = nn.Sequential(*layers)
        # Called through .forward(): the module-call machinery costs more than these small layers on a CPU
        self._layers = [*self.base, *self.heads]
        self._numpy_layers: list[Callable[[np.ndarray], np.ndarray]] | None = None

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: a batch of observations
        :return: the logits of every head, shape (batch, n_heads, n_actions)
        """
        x = self.extract_features(obs, self.features_extractor)
        for layer in self._layers:
            x = layer.forward(x)
        return x

    def _apply(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        # Moving or casting the parameters invalidates the NumPy views of them
        self._numpy_layers = None
        return super()._apply(*args, **kwargs)

    @property
    def has_numpy_forward(self) -> bool:
        """Whether ``numpy_forward`` can be used: a flat Box observation, an MLP with ReLU or Tanh, on the CPU."""
        return (
            isinstance(self.features_extractor, FlattenExtractor)
            and isinstance(self.observation_space, spaces.Box)
            and self.activation_fn in _NUMPY_ACTIVATIONS
            and all(parameter.device.type == "cpu" for parameter in self.parameters())
        )

    def numpy_forward(self, obs: np.ndarray) -> np.ndarray:
        """
        ``forward`` computed with NumPy on views of the (CPU) parameters, for acting: a few small matrix products
        in NumPy cost far less than torch's per-operation overhead. Only when ``has_numpy_forward``.

        :param obs: a batch of observations, shape (batch, *observation_shape)
        :return: the logits of every head, shape (batch, n_heads, n_actions), float32
        """
        if self._numpy_layers is None:
            self._numpy_layers = [_numpy_layer(layer) for layer in self._layers]
        x = np.asarray(obs, dtype=np.float32).reshape(len(obs), -1)
        for layer in self._numpy_layers:
            x = layer(x)
        return x

    def log_probs(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: a batch of observations
        :return: log of the ensemble's mean probability that each action is optimal, shape (batch, n_actions)
        """
        return mean_log_sigmoid(self(obs))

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
            )
        )
        return data


def mean_log_sigmoid(logits: th.Tensor) -> th.Tensor:
    """
    Log of the mean over heads of ``sigmoid(logits)``, computed stably.

    :param logits: shape (batch, n_heads, n_actions)
    :return: shape (batch, n_actions)
    """
    n_heads = logits.shape[1]
    return th.logsumexp(nn.functional.logsigmoid(logits), dim=1) - math.log(n_heads)


_NUMPY_ACTIVATIONS: dict[type[nn.Module], Callable[[np.ndarray], np.ndarray]] = {
    nn.ReLU: lambda x: np.maximum(x, 0.0),
    nn.Tanh: np.tanh,
}


def _numpy_layer(layer: nn.Module) -> Callable[[np.ndarray], np.ndarray]:
    """The NumPy twin of one layer of the ensemble, reading its parameters through views (no copies)."""
    if isinstance(layer, nn.Linear):
        weight_t, bias = layer.weight.detach().numpy().T, layer.bias.detach().numpy()
        return lambda x: x @ weight_t + bias
    if isinstance(layer, MultiHeadLinear):
        weight, head_bias = layer.weight.detach().numpy(), layer.bias.detach().numpy()
        # (heads, batch, in) @ (heads, in, out) -> (batch, heads, out)
        return lambda x: np.matmul(x.transpose(1, 0, 2), weight).transpose(1, 0, 2) + head_bias
    if isinstance(layer, nn.Unflatten):
        sizes = tuple(layer.unflattened_size)
        return lambda x: x.reshape(len(x), *sizes)
    if type(layer) in _NUMPY_ACTIVATIONS:
        return _NUMPY_ACTIVATIONS[type(layer)]
    raise TypeError(f"no NumPy twin for {type(layer).__name__}")
