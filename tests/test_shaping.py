"""The equations of the paper, checked against their definitions."""

import math

import numpy as np
import pytest
import torch as th
from torch.nn import functional as F

from sb3_policy_shaping.common import (
    boltzmann_temperature,
    consistency_loss,
    shaped_action_probs,
    shaping_beta,
)
from sb3_policy_shaping.common.shaping import sample_from_logits, shaped_logits_np


def likelihood(y: float, h: int, c: float) -> float:
    """Eq. 2 written out."""
    return y * c**h * (1 - c) ** (1 - h) + (1 - y) * c ** (1 - h) * (1 - c) ** h


@pytest.mark.parametrize("consistency", [0.6, 0.75, 0.9, 0.99])
def test_consistency_loss_is_eq_3(consistency):
    logits = th.tensor([-3.0, -0.5, 0.0, 0.7, 4.0, 2.0])
    labels = th.tensor([1.0, 0.0, 1.0, 1.0, 0.0, 0.0])
    expected = np.mean([-math.log(likelihood(float(th.sigmoid(z)), int(h), consistency)) for z, h in zip(logits, labels)])
    assert consistency_loss(logits, labels, consistency).item() == pytest.approx(expected, rel=1e-5)


def test_consistency_loss_limits():
    logits = th.linspace(-6, 6, 13)
    labels = (th.arange(13) % 2).float()
    bce = F.binary_cross_entropy_with_logits(logits, labels)
    flipped_bce = F.binary_cross_entropy_with_logits(logits, 1 - labels)
    # C = 1 is BCE, C = 0 is BCE with flipped labels (exactly, and as limits)
    assert consistency_loss(logits, labels, 1.0).item() == pytest.approx(bce.item(), rel=1e-6)
    assert consistency_loss(logits, labels, 0.0).item() == pytest.approx(flipped_bce.item(), rel=1e-6)
    assert consistency_loss(logits, labels, 1 - 1e-7).item() == pytest.approx(bce.item(), rel=1e-4)
    assert consistency_loss(logits, labels, 1e-7).item() == pytest.approx(flipped_bce.item(), rel=1e-4)
    # C = 0.5: the labels carry no information
    assert consistency_loss(logits, labels, 0.5).item() == pytest.approx(math.log(2), rel=1e-6)


def test_consistency_loss_is_finite_with_gradients_for_extreme_logits():
    logits = th.tensor([-1e4, -50.0, 50.0, 1e4], requires_grad=True)
    labels = th.tensor([1.0, 0.0, 1.0, 0.0])
    for c in (0.0, 0.3, 1.0):
        loss = consistency_loss(logits, labels, c)
        (grad,) = th.autograd.grad(loss, logits)
        assert th.isfinite(loss) and th.isfinite(grad).all()


@pytest.mark.parametrize("consistency", [0.6, 0.75, 0.9])
@pytest.mark.parametrize("n_positive,n_negative", [(1, 0), (3, 1), (2, 5), (4, 4), (0, 2)])
def test_loss_matches_discrete_policy_shaping_posterior(consistency, n_positive, n_negative):
    """With y in {0, 1} the loss is -log P(h | y): the posterior with a uniform prior is eq. 1."""
    labels = th.tensor([1.0] * n_positive + [0.0] * n_negative)
    n = len(labels)
    # y -> 1 and y -> 0 through very large logits; the loss is a mean, so multiply by n for the sum
    log_p_optimal = -n * consistency_loss(th.full((n,), 40.0), labels, consistency).item()
    log_p_not_optimal = -n * consistency_loss(th.full((n,), -40.0), labels, consistency).item()
    posterior = 1.0 / (1.0 + math.exp(log_p_not_optimal - log_p_optimal))
    delta = n_positive - n_negative
    eq_1 = consistency**delta / (consistency**delta + (1 - consistency) ** delta)
    assert posterior == pytest.approx(eq_1, rel=1e-6)


def test_boltzmann_temperature_is_eq_4():
    assert boltzmann_temperature(0) == pytest.approx(100.0)
    assert boltzmann_temperature(25_000) == pytest.approx(0.05 + 99.95 * math.exp(-1))
    assert boltzmann_temperature(10**9) == pytest.approx(0.05)
    assert boltzmann_temperature(100, t0=2.0, t_min=1.0, decay=100.0) == pytest.approx(1.0 + math.exp(-1))
    temperatures = [boltzmann_temperature(t) for t in range(0, 200_000, 5000)]
    assert all(a > b for a, b in zip(temperatures, temperatures[1:]))


def test_shaping_beta():
    assert shaping_beta(0, 0.99999) == 0.5
    assert shaping_beta(100_000, 0.99999) == pytest.approx(0.5 * 0.99999**100_000)
    assert shaping_beta(10**8, 0.9) == 0.0  # underflows cleanly to 0
    with pytest.raises(ValueError, match="attenuation"):
        shaping_beta(10, 1.0)
    with pytest.raises(ValueError, match="attenuation"):
        shaping_beta(10, 0.0)


def test_shaped_action_probs_is_eq_5():
    q = th.tensor([[1.0, 2.0, 0.5, -1.0]])
    pi_f = th.tensor([[0.9, 0.2, 0.5, 0.02]])
    temperature, beta = 0.7, 0.3
    pi_r = th.softmax(q / temperature, dim=1)
    expected = pi_r * pi_f.clamp(0.5 - beta, 0.5 + beta)
    expected = expected / expected.sum()
    result = shaped_action_probs(q, pi_f, temperature, beta)
    assert isinstance(result, th.Tensor)
    assert th.allclose(result, expected, atol=1e-6)
    # NumPy in, NumPy out
    assert np.allclose(shaped_action_probs(q.numpy(), pi_f.numpy(), temperature, beta), expected.numpy(), atol=1e-6)


def test_shaped_action_probs_special_cases():
    q = th.tensor([[0.3, -0.2, 1.0]])
    pi_f = th.tensor([[1.0, 0.0, 0.4]])
    boltzmann = th.softmax(q / 2.0, dim=1)
    # beta = 0: the feedback factor is uniform
    assert th.allclose(shaped_action_probs(q, pi_f, 2.0, 0.0), boltzmann, atol=1e-6)
    # A uniform feedback factor changes nothing whatever beta
    assert th.allclose(shaped_action_probs(q, th.full_like(q, 0.5), 2.0, 0.5), boltzmann, atol=1e-6)
    # beta = 0.5 and pi_F = 0 for an action: that action is (all but) never taken (pi_F is floored at 1e-30)
    assert shaped_action_probs(q, pi_f, 2.0, 0.5)[0, 1].item() < 1e-29


@pytest.mark.parametrize("temperature", [1e-3, 0.05, 1.0, 100.0])
def test_shaped_action_probs_never_nan_or_overflow(temperature):
    big = float(np.finfo(np.float32).max)
    q = th.tensor([[big, -big, 0.0, 1.0], [1e30, 1e30, -1e30, 5.0], [0.0, 0.0, 0.0, 0.0]])
    pi_f = th.tensor([[0.0, 1.0, 0.5, 0.5], [0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0]])
    for beta in (0.0, 0.2, 0.5):
        probs = shaped_action_probs(q, pi_f, temperature, beta)
        assert th.isfinite(probs).all()
        assert th.allclose(probs.sum(dim=1), th.ones(3), atol=1e-6)


def test_shaped_action_probs_bad_input():
    q = th.zeros(1, 3)
    with pytest.raises(ValueError, match="temperature"):
        shaped_action_probs(q, th.full_like(q, 0.5), 0.0, 0.1)
    with pytest.raises(ValueError, match="beta"):
        shaped_action_probs(q, th.full_like(q, 0.5), 1.0, 0.6)
    with pytest.raises(ValueError, match="feedback_probs"):
        shaped_action_probs(q, th.full_like(q, 1.5), 1.0, 0.1)
    with pytest.raises(ValueError, match="consistency"):
        consistency_loss(q, q, 1.5)


def test_sampling_follows_the_distribution():
    np.random.seed(0)
    logits = shaped_logits_np(np.array([[0.0, 1.0, 2.0]]), np.log(np.array([[0.9, 0.5, 0.1]])), 1.0, 0.4)
    expected = np.exp(logits) / np.exp(logits).sum()
    draws = sample_from_logits(np.repeat(logits, 20_000, axis=0))
    frequencies = np.bincount(draws, minlength=3) / len(draws)
    # 20k draws: the standard error of each frequency is below 0.004
    assert np.allclose(frequencies, expected[0], atol=0.015)


@pytest.mark.parametrize("consistency", [0.0, 0.5, 0.7, 1.0])
def test_consistency_loss_keeps_float64(consistency):
    logits = th.linspace(-8, 8, 17, dtype=th.float64)
    labels = (th.arange(17) % 3 == 0).double()
    loss = consistency_loss(logits, labels, consistency)
    assert loss.dtype == th.float64
    expected = np.mean(
        [-math.log(likelihood(1 / (1 + math.exp(-float(z))), int(h), consistency)) for z, h in zip(logits, labels)]
    )
    assert loss.item() == pytest.approx(expected, rel=1e-12)
