"""The equations of Deep Policy Shaping (section 3 of the paper), as plain functions on tensors."""

import math

import torch as th
from torch.nn import functional as F

# Probabilities of optimality are floored at this value before their log is taken (only reached when beta = 0.5)
_PROBABILITY_FLOOR = 1e-30


def check_consistency(consistency: float, name: str = "consistency") -> float:
    if not 0.0 <= consistency <= 1.0:
        raise ValueError(f"{name} must be in [0, 1] (the probability that a label is right), got {consistency}")
    return float(consistency)


def check_attenuation(attenuation: float, name: str = "attenuation") -> float:
    if not 0.0 < attenuation < 1.0:
        raise ValueError(f"{name} must be in the open interval (0, 1), got {attenuation}")
    return float(attenuation)


def boltzmann_temperature(t: float, t0: float = 100.0, t_min: float = 0.05, decay: float = 25_000.0) -> float:
    """
    Temperature of the Boltzmann exploration at time step ``t`` (eq. 4): ``T(t) = t_min + (t0 - t_min) exp(-t / decay)``.

    :param t: the number of time steps done so far (>= 0)
    :param t0: the temperature at ``t = 0`` (> 0)
    :param t_min: the temperature as ``t`` goes to infinity (> 0)
    :param decay: the time constant of the decay, in time steps (> 0)
    :return: the temperature
    """
    if t < 0:
        raise ValueError(f"t must be >= 0, got {t}")
    return t_min + (t0 - t_min) * math.exp(-t / decay)


def shaping_beta(t: float, attenuation: float) -> float:
    """
    Half-width of the interval the feedback probabilities are clamped to at time step ``t``:
    ``beta(t) = 0.5 * attenuation ** t`` (section 3.3), so that pi_F lies in ``[0.5 - beta, 0.5 + beta]``.

    :param t: the number of time steps done so far (>= 0)
    :param attenuation: alpha, in (0, 1): how fast the feedback loses its influence
    :return: beta, in (0, 0.5]
    """
    if t < 0:
        raise ValueError(f"t must be >= 0, got {t}")
    check_attenuation(attenuation)
    return 0.5 * math.exp(t * math.log(attenuation))


def boltzmann_log_probs(q_values: th.Tensor, temperature: float) -> th.Tensor:
    """
    Log of the Boltzmann distribution ``softmax(Q / T)`` over the last dimension, without overflow for any finite Q.

    :param q_values: Q-values, shape (..., n_actions)
    :param temperature: T > 0
    :return: log-probabilities, same shape
    """
    # Subtracting the max first keeps Q / T finite or -inf (never +inf, never NaN) for T as small as 1e-3
    shifted = q_values - q_values.max(dim=-1, keepdim=True).values
    return F.log_softmax(shifted / temperature, dim=-1)


def shaped_log_probs(
    q_values: th.Tensor, feedback_log_probs: th.Tensor | None, temperature: float, beta: float
) -> th.Tensor:
    """
    Log of the shaped policy of eq. 5, ``pi ∝ pi_R * clamp(pi_F, 0.5 - beta, 0.5 + beta)``, computed in log space.

    :param q_values: Q-values, shape (..., n_actions)
    :param feedback_log_probs: log of the probability that each action is optimal, same shape;
        ``None`` stands for no feedback (a uniform factor, so the result is the Boltzmann distribution)
    :param temperature: Boltzmann temperature T > 0
    :param beta: clamping half-width in [0, 0.5]
    :return: normalised log-probabilities, same shape as ``q_values``
    """
    log_pi_r = boltzmann_log_probs(q_values, temperature)
    if feedback_log_probs is None or beta <= 0.0:
        return log_pi_r
    low = math.log(max(0.5 - beta, _PROBABILITY_FLOOR))
    high = math.log(0.5 + beta)
    log_pi_f = feedback_log_probs.clamp(min=low, max=high)
    return F.log_softmax(log_pi_r + log_pi_f, dim=-1)


def shaped_action_probs(q_values: th.Tensor, feedback_probs: th.Tensor, temperature: float, beta: float) -> th.Tensor:
    """
    The shaped action distribution of eq. 5: ``pi ∝ softmax(Q / T) * clamp(pi_F, 0.5 - beta, 0.5 + beta)``.

    Computed in log space: no NaN or overflow for any finite Q and any T >= 1e-3.

    :param q_values: Q-values, shape (..., n_actions)
    :param feedback_probs: probability that each action is optimal (pi_F), same shape, in [0, 1]
    :param temperature: Boltzmann temperature T > 0
    :param beta: clamping half-width in [0, 0.5]
    :return: the action probabilities, same shape, summing to 1 over the last dimension
    """
    if not temperature > 0.0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    if not 0.0 <= beta <= 0.5:
        raise ValueError(f"beta must be in [0, 0.5], got {beta}")
    feedback_log_probs = th.log(feedback_probs.clamp(min=_PROBABILITY_FLOOR, max=1.0))
    return shaped_log_probs(q_values, feedback_log_probs, temperature, beta).exp()


def consistency_loss(logits: th.Tensor, labels: th.Tensor, consistency: float) -> th.Tensor:
    """
    The noisy-label loss of eq. 2-3, averaged over the batch:
    ``-log(y C^h (1 - C)^(1 - h) + (1 - y) C^(1 - h) (1 - C)^h)`` with ``y = sigmoid(logits)``.

    It is the binary cross-entropy at C = 1, the cross-entropy with flipped labels at C = 0 and a constant
    (log 2) at C = 0.5. Computed from the logits with log-sum-exp, so it is finite for any finite logits.

    :param logits: logits of the probability of optimality of the labelled actions, any shape
    :param labels: feedback h in {0, 1}, broadcastable to ``logits``
    :param consistency: C in [0, 1], the probability that a label is right
    :return: the mean loss (a scalar tensor)
    """
    check_consistency(consistency)
    labels = labels.to(logits.dtype)
    # c_h = P(h | optimal) = C if h = 1 else 1 - C; P(h | not optimal) = 1 - c_h
    c_h = labels * consistency + (1.0 - labels) * (1.0 - consistency)
    log_likelihood = th.logaddexp(
        th.log(c_h) + F.logsigmoid(logits),
        th.log1p(-c_h) + F.logsigmoid(-logits),
    )
    return -log_likelihood.mean()
