"""
NumPy twins of small MLPs, for acting on a CPU.

Choosing an action runs one tiny network on one observation per environment: on a CPU torch's overhead per
operation (tens of microseconds) costs more than the arithmetic, and a few NumPy matrix products cost far less.
The twins read the parameters through NumPy views of the (CPU) tensors, so they always see the current weights
(optimizers and ``load_state_dict`` update parameters in place); moving a module drops its twin.
"""

from collections.abc import Callable, Iterable

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from torch import nn

NumpyLayer = Callable[[np.ndarray], np.ndarray]

NUMPY_ACTIVATIONS: dict[type[nn.Module], NumpyLayer] = {
    nn.ReLU: lambda x: np.maximum(x, 0.0),
    nn.Tanh: np.tanh,
}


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
        import torch as th

        self.n_heads, self.in_features, self.out_features = n_heads, in_features, out_features
        self.weight = nn.Parameter(th.empty(n_heads, in_features, out_features))
        self.bias = nn.Parameter(th.empty(n_heads, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # The same initialisation as nn.Linear, for each head independently
        bound = 1.0 / np.sqrt(self.in_features) if self.in_features > 0 else 0.0
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x):  # type: ignore[no-untyped-def]
        import torch as th

        if x.dim() == 2:
            x = x.unsqueeze(1).expand(-1, self.n_heads, -1)
        # (heads, batch, in) @ (heads, in, out) -> (batch, heads, out)
        return th.baddbmm(self.bias.unsqueeze(1), x.transpose(0, 1), self.weight).transpose(0, 1)

    def extra_repr(self) -> str:
        return f"n_heads={self.n_heads}, in_features={self.in_features}, out_features={self.out_features}"


class ObservationNormalizer(nn.Module):
    """
    Standardises flat observations feature by feature, ``clip((x - mean) / std, -clip, clip)``, with statistics
    that are set from data (``set_statistics``), not trained. They are buffers: saved with the module.

    :param n_features: number of features of an observation
    :param clip: bound of the standardised values (as VecNormalize's ``clip_obs``)
    :param epsilon: added to the variance (as VecNormalize's)
    """

    def __init__(self, n_features: int, clip: float = 10.0, epsilon: float = 1e-8) -> None:
        super().__init__()
        import torch as th

        self.clip, self.epsilon = clip, epsilon
        self.register_buffer("mean", th.zeros(n_features))
        self.register_buffer("std", th.ones(n_features))

    def set_statistics(self, observations: np.ndarray) -> None:
        """
        Take the mean and standard deviation of ``observations`` (shape (n, n_features)); in place, so that NumPy
        twins see them.
        """
        import torch as th

        observations = np.asarray(observations, dtype=np.float64).reshape(len(observations), -1)
        if len(observations) == 0:
            return
        self.mean.copy_(th.as_tensor(observations.mean(axis=0)))
        self.std.copy_(th.as_tensor(np.sqrt(observations.var(axis=0) + self.epsilon)))

    def forward(self, x):  # type: ignore[no-untyped-def]
        return ((x - self.mean) / self.std).clamp(-self.clip, self.clip)

    def extra_repr(self) -> str:
        return f"n_features={len(self.mean)}, clip={self.clip}"


def numpy_layer(layer: nn.Module) -> NumpyLayer:
    """
    The NumPy twin of one layer (``Linear``, ``MultiHeadLinear``, ``ObservationNormalizer``, ``Unflatten``,
    ``Flatten``, ReLU, Tanh).
    """
    if isinstance(layer, nn.Linear):
        weight_t = layer.weight.detach().numpy().T
        if layer.bias is None:
            return lambda x: x @ weight_t
        bias = layer.bias.detach().numpy()
        return lambda x: x @ weight_t + bias
    if isinstance(layer, MultiHeadLinear):
        weight, head_bias = layer.weight.detach().numpy(), layer.bias.detach().numpy()
        return lambda x: np.matmul(x.transpose(1, 0, 2), weight).transpose(1, 0, 2) + head_bias
    if isinstance(layer, ObservationNormalizer):
        mean, std, clip = layer.mean.numpy(), layer.std.numpy(), layer.clip
        return lambda x: np.clip((x - mean) / std, -clip, clip)
    if isinstance(layer, nn.Unflatten):
        sizes = tuple(layer.unflattened_size)
        return lambda x: x.reshape(len(x), *sizes)
    if isinstance(layer, nn.Flatten):
        return lambda x: x.reshape(len(x), -1)
    if type(layer) in NUMPY_ACTIVATIONS:
        return NUMPY_ACTIVATIONS[type(layer)]
    raise TypeError(f"no NumPy twin for {type(layer).__name__}")


def has_numpy_twin(
    features_extractor: BaseFeaturesExtractor, observation_space: spaces.Space, layers: Iterable[nn.Module]
) -> bool:
    """Whether a network (a features extractor, then ``layers``) has a NumPy twin: flat Box input, CPU, known layers."""
    layers = list(layers)
    known = (nn.Linear, MultiHeadLinear, ObservationNormalizer, nn.Unflatten, nn.Flatten, *NUMPY_ACTIVATIONS)
    return (
        isinstance(features_extractor, FlattenExtractor)
        and isinstance(observation_space, spaces.Box)
        and all(isinstance(layer, known) for layer in layers)
        and all(tensor.device.type == "cpu" for layer in layers for tensor in (*layer.parameters(), *layer.buffers()))
    )


def numpy_mlp(layers: Iterable[nn.Module]) -> Callable[[np.ndarray], np.ndarray]:
    """The NumPy twin of a flat-input network made of ``layers``: observations (batch, ...) -> outputs, float32."""
    twins = [numpy_layer(layer) for layer in layers]

    def forward(obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32).reshape(len(obs), -1)
        for twin in twins:
            x = twin(x)
        return x

    return forward
