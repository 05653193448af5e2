"""
Networks of the same layer sizes for K runs at once: the weights of every run stacked on a first dimension, one
batched matrix product per layer for all runs, and the optimiser and gradient clipping applied run by run.
"""

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_policy_shaping.checks import check_positive_int


class StackedMLP(nn.Module):
    """
    K multilayer perceptrons with the same layer sizes and ReLU between layers (as SB3's ``create_mlp`` builds the
    Q-networks and the feedback network's layers): ``forward`` maps inputs (K, batch, sizes[0]) to (K, batch,
    sizes[-1]), run k through its own weights. Weights are initialised as ``nn.Linear`` does, run by run.

    :param n_runs: K (>= 1)
    :param sizes: the layer sizes, input first (at least two)
    :param generator: the generator of the initial weights (default: torch's global one)
    """

    def __init__(self, n_runs: int, sizes: Sequence[int], generator: th.Generator | None = None) -> None:
        super().__init__()
        self.n_runs = check_positive_int(n_runs, "n_runs")
        if len(sizes) < 2:
            raise ValueError(f"sizes must hold an input and an output size at least, got {list(sizes)}")
        self.sizes = [check_positive_int(size, "sizes") for size in sizes]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for in_size, out_size in zip(self.sizes[:-1], self.sizes[1:]):
            bound = 1.0 / math.sqrt(in_size)  # nn.Linear's initialisation (kaiming_uniform with a = sqrt(5))
            weight = th.empty(n_runs, in_size, out_size).uniform_(-bound, bound, generator=generator)
            bias = th.empty(n_runs, 1, out_size).uniform_(-bound, bound, generator=generator)
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(bias))
        # (the layers as a plain list: indexing a ParameterList costs more than the product of a few rows)
        self._layers = list(zip(self.weights, self.biases))

    def _apply(self, *args: Any, **kwargs: Any) -> Any:
        # (.to() and the like may put new Parameter objects in the lists: the plain list follows them)
        module = super()._apply(*args, **kwargs)
        self._layers = list(zip(self.weights, self.biases))
        return module

    def forward(self, x: th.Tensor) -> th.Tensor:
        *hidden, (last_weight, last_bias) = self._layers
        for weight, bias in hidden:
            x = th.baddbmm(bias, x, weight).relu_()
        return th.baddbmm(last_bias, x, last_weight)

    @staticmethod
    def linear_layers(module: nn.Module) -> list[nn.Linear]:
        return [layer for layer in module.modules() if isinstance(layer, nn.Linear)]

    @th.no_grad()
    def load_run(self, run: int, module: nn.Module) -> None:
        """Give run ``run`` the weights of ``module`` (an MLP of the same sizes: its ``nn.Linear`` layers in order)."""
        layers = self.linear_layers(module)
        if [layers[0].in_features, *(layer.out_features for layer in layers)] != self.sizes:
            raise ValueError(f"module: expected linear layers of sizes {self.sizes}, got {module}")
        for weight, bias, layer in zip(self.weights, self.biases, layers):
            weight[run].copy_(layer.weight.T)
            bias[run, 0].copy_(layer.bias)

    @th.no_grad()
    def store_run(self, run: int, module: nn.Module) -> None:
        """Write run ``run``'s weights into ``module`` (the reverse of ``load_run``)."""
        for weight, bias, layer in zip(self.weights, self.biases, self.linear_layers(module)):
            layer.weight.copy_(weight[run].T)
            layer.bias.copy_(bias[run, 0])


class StackedEnsemble(nn.Module):
    """
    K feedback ensembles (``FeedbackEnsemble`` with a flat observation and linear heads): an optional
    standardisation of the observations with each run's statistics, a ``StackedMLP`` base whose last layer holds
    every head, and the logits reshaped to (K, batch, n_heads, n_actions).

    :param n_runs: K
    :param observation_size: size of a (flat) observation
    :param net_arch: layer sizes of the base
    :param n_heads: heads of each ensemble
    :param n_actions: number of discrete actions
    :param normalize_observations: whether the observations are standardised (clip 10, as ``ObservationNormalizer``)
    :param generator: the generator of the initial weights
    """

    mean: th.Tensor
    std: th.Tensor

    def __init__(
        self,
        n_runs: int,
        observation_size: int,
        net_arch: Sequence[int],
        n_heads: int,
        n_actions: int,
        normalize_observations: bool = True,
        generator: th.Generator | None = None,
    ) -> None:
        super().__init__()
        self.n_heads, self.n_actions = n_heads, n_actions
        self.mlp = StackedMLP(n_runs, [observation_size, *net_arch, n_heads * n_actions], generator)
        self.normalize_observations = normalize_observations
        self.clip = 10.0
        self.register_buffer("mean", th.zeros(n_runs, 1, observation_size))
        self.register_buffer("std", th.ones(n_runs, 1, observation_size))

    def set_statistics(self, run: int, observations: np.ndarray, epsilon: float = 1e-8) -> None:
        """Run ``run``'s standardisation from its labelled observations (as ``ObservationNormalizer.set_statistics``)."""
        observations = np.asarray(observations, dtype=np.float64).reshape(len(observations), -1)
        if len(observations):
            self.mean[run, 0] = th.as_tensor(observations.mean(axis=0))
            self.std[run, 0] = th.as_tensor(np.sqrt(observations.var(axis=0) + epsilon))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        x = observations
        if self.normalize_observations:
            x = ((x - self.mean) / self.std).clamp(-self.clip, self.clip)
        logits = self.mlp(x)
        return logits.view(*logits.shape[:2], self.n_heads, self.n_actions)


def clip_grad_norm_per_run(parameters: Sequence[th.Tensor], max_norm: th.Tensor) -> th.Tensor:
    """
    ``th.nn.utils.clip_grad_norm_`` run by run: the gradients of run k (index k of each stacked parameter) are
    scaled by ``min(1, max_norm[k] / (norm_k + 1e-6))``, ``norm_k`` the 2-norm of all of run k's gradients.

    :param parameters: stacked parameters (runs first) with gradients
    :param max_norm: the largest norm of each run, shape (K,)
    :return: the norms before clipping, shape (K,)
    """
    grads = [p.grad for p in parameters if p.grad is not None]
    squares = th.stack([g.pow(2).reshape(len(g), -1).sum(dim=1) for g in grads]).sum(dim=0)
    norms = squares.sqrt()
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for grad in grads:
        grad.mul_(scale.view(-1, *([1] * (grad.dim() - 1))))
    return norms


class StackedAdam:
    """
    Adam (``th.optim.Adam``'s algorithm, coupled L2 weight decay) over stacked parameters, with a learning rate and
    a weight decay per run: the same as K Adams each stepping its own run's parameters, all at the same steps.

    :param parameters: stacked parameters (runs first)
    :param lr: learning rate of each run, shape (K,)
    :param weight_decay: weight decay of each run, shape (K,) (default none)
    :param betas: Adam's coefficients of the running averages
    :param eps: added to the denominator
    """

    def __init__(
        self,
        parameters: Sequence[th.Tensor],
        lr: th.Tensor,
        weight_decay: th.Tensor | None = None,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.parameters = list(parameters)
        self.lr = lr
        self.weight_decay = weight_decay
        self.betas, self.eps = betas, eps
        self.steps = 0
        self.exp_avg = [th.zeros_like(p) for p in self.parameters]
        self.exp_avg_sq = [th.zeros_like(p) for p in self.parameters]
        # (each run's learning rate and weight decay, shaped to broadcast over each parameter)
        shapes = [(-1, *([1] * (p.dim() - 1))) for p in self.parameters]
        self._lrs = [lr.view(shape) for shape in shapes]
        self._decays = None if weight_decay is None else [weight_decay.view(shape) for shape in shapes]

    def zero_grad(self) -> None:
        for p in self.parameters:
            p.grad = None

    @th.no_grad()
    def step(self) -> None:
        """One step of every parameter that has a gradient (each operation applied to all of them at once)."""
        held = [index for index, p in enumerate(self.parameters) if p.grad is not None]
        if not held:
            return
        self.steps += 1
        beta1, beta2 = self.betas
        bias_correction1 = 1.0 - beta1**self.steps
        bias_correction2_sqrt = math.sqrt(1.0 - beta2**self.steps)
        parameters = [self.parameters[i] for i in held]
        grads = [p.grad for p in parameters if p.grad is not None]  # (all of them: see held)
        exp_avgs = [self.exp_avg[i] for i in held]
        exp_avg_sqs = [self.exp_avg_sq[i] for i in held]
        if self._decays is not None:
            grads = list(th._foreach_add(grads, th._foreach_mul(parameters, [self._decays[i] for i in held])))
        th._foreach_lerp_(exp_avgs, grads, 1.0 - beta1)
        th._foreach_mul_(exp_avg_sqs, beta2)
        th._foreach_addcmul_(exp_avg_sqs, grads, grads, value=1.0 - beta2)
        denominators = th._foreach_sqrt(exp_avg_sqs)
        th._foreach_div_(denominators, bias_correction2_sqrt)
        th._foreach_add_(denominators, self.eps)
        updates = th._foreach_div(exp_avgs, denominators)
        th._foreach_mul_(updates, [self._lrs[i] / bias_correction1 for i in held])
        th._foreach_sub_(parameters, updates)
