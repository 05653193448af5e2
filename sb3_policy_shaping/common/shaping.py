"""The equations of Deep Policy Shaping (section 3 of the paper), as plain functions on tensors."""

import math
from typing import TypeVar

import numpy as np
import torch as th
from torch.nn import functional as F

from sb3_policy_shaping import paper
from sb3_policy_shaping.checks import check_attenuation, check_consistency
from sb3_policy_shaping.numpy_twin import clip

# Probabilities of optimality are floored at this value before their log is taken (only reached when beta = 0.5)
_PROBABILITY_FLOOR = 1e-30


def boltzmann_temperature(
    t: float,
    t0: float | np.ndarray = paper.TEMPERATURE_INITIAL,
    t_min: float | np.ndarray = paper.TEMPERATURE_FINAL,
    decay: float | np.ndarray = paper.TEMPERATURE_DECAY,
) -> float | np.ndarray:
    """
    Temperature of the Boltzmann exploration at time step ``t`` (eq. 4): ``T(t) = t_min + (t0 - t_min) exp(-t / decay)``.

    :param t: the number of time steps done so far (>= 0)
    :param t0: the temperature at ``t = 0`` (> 0)
    :param t_min: the temperature as ``t`` goes to infinity (> 0)
    :param decay: the time constant of the decay, in time steps (> 0)
    :return: the temperature (an array of them where the schedule's parameters are arrays: one per run)
    """
    if t < 0:
        raise ValueError(f"t must be >= 0, got {t}")
    if isinstance(decay, np.ndarray):
        return t_min + (t0 - t_min) * np.exp(-t / decay)
    return t_min + (t0 - t_min) * math.exp(-t / decay)


def attenuation_weight(t: float, attenuation: float | np.ndarray) -> float | np.ndarray:
    """
    The weight of the feedback at time step ``t``, ``alpha ** t``: DPS clamps pi_F to ``0.5 +- 0.5 alpha^t``
    (section 3.3) and DQN-TAMER weighs its human reward by ``alpha_h = alpha^t``.

    :param t: the number of time steps done so far (>= 0)
    :param attenuation: alpha, in (0, 1): how fast the feedback loses its influence (or an array of them, one per
        run: then an array of weights)
    :return: ``alpha ** t``, in (0, 1]
    """
    if t < 0:
        raise ValueError(f"t must be >= 0, got {t}")
    if isinstance(attenuation, np.ndarray):
        if not np.all((attenuation > 0.0) & (attenuation < 1.0)):
            raise ValueError(f"attenuation must lie in (0, 1), got {attenuation}")
        return np.exp(t * np.log(attenuation))
    check_attenuation(attenuation)
    return math.exp(t * math.log(attenuation))


def human_reward_target(labels: th.Tensor) -> th.Tensor:
    """
    What DQN-TAMER's human reward H(s, a) is trained towards for a label: +1 for "optimal", -1 for "not optimal".

    :param labels: the labels, 0 or 1
    """
    return 2.0 * labels - 1.0


def shaping_beta(t: float, attenuation: float | np.ndarray) -> float | np.ndarray:
    """
    Half-width of the interval the feedback probabilities are clamped to at time step ``t``:
    ``beta(t) = 0.5 * attenuation ** t`` (section 3.3), so that pi_F lies in ``[0.5 - beta, 0.5 + beta]``.

    :param t: the number of time steps done so far (>= 0)
    :param attenuation: alpha, in (0, 1): how fast the feedback loses its influence
    :return: beta, in (0, 0.5]
    """
    return 0.5 * attenuation_weight(t, attenuation)


ArrayOrTensor = TypeVar("ArrayOrTensor", np.ndarray, th.Tensor)


def _to_numpy(values: np.ndarray | th.Tensor) -> np.ndarray:
    if isinstance(values, th.Tensor):
        return values.detach().cpu().numpy().astype(np.float64, copy=False)
    return np.asarray(values, dtype=np.float64)


def _like(result: np.ndarray, reference: ArrayOrTensor) -> ArrayOrTensor:
    if isinstance(reference, th.Tensor):
        return th.as_tensor(result, dtype=reference.dtype, device=reference.device)
    return result


def _log_softmax(logits: np.ndarray) -> np.ndarray:
    # Rows hold at least one finite value; -inf entries (probability 0) stay -inf
    shifted = logits - logits.max(axis=-1, keepdims=True)
    return shifted - np.log(np.exp(shifted).sum(axis=-1, keepdims=True))


def boltzmann_logits_np(q_values: np.ndarray, temperature: float | np.ndarray) -> np.ndarray:
    """
    Unnormalised log-probabilities of ``softmax(Q / T)``: ``(Q - max Q) / T``, at most 0, finite or -inf for any
    finite Q and T >= 1e-3 (float64 NumPy; the hot path of action selection). ``temperature``: one value, or one per
    row (shape (batch, 1)).
    """
    # (the ufunc's reduce: ndarray.max's Python wrapper costs more than the maximum of a few values)
    return (q_values - np.maximum.reduce(q_values, axis=-1, keepdims=True)) / temperature


def shaped_logits_np(
    q_values: np.ndarray,
    feedback_log_probs: np.ndarray | None,
    temperature: float | np.ndarray,
    beta: float | np.ndarray,
) -> np.ndarray:
    """
    Unnormalised log-probabilities of the shaped policy of eq. 5 (float64 NumPy; the hot path of action
    selection): ``(Q - max Q) / T + log clamp(pi_F, 0.5 - beta, 0.5 + beta)``. Every row has an entry >= log(1e-30).
    ``temperature`` and ``beta``: one value each, or one per row (shape (batch, 1), as the batched engine's runs).
    """
    logits = boltzmann_logits_np(q_values, temperature)
    if feedback_log_probs is None:
        return logits
    if not isinstance(beta, np.ndarray) or beta.ndim == 0:
        if beta <= 0.0:
            return logits
        low: float | np.ndarray = math.log(max(0.5 - beta, _PROBABILITY_FLOOR))
        high: float | np.ndarray = math.log(0.5 + beta)
    else:
        beta = np.asarray(beta, dtype=np.float64)
        low, high = np.log(np.maximum(0.5 - beta, _PROBABILITY_FLOOR)), np.log(0.5 + beta)
    return logits + clip(feedback_log_probs, low, high)


def shaped_log_probs(
    q_values: ArrayOrTensor, feedback_log_probs: ArrayOrTensor | None, temperature: float, beta: float
) -> ArrayOrTensor:
    """
    Log of the shaped policy of eq. 5, ``pi ∝ pi_R * clamp(pi_F, 0.5 - beta, 0.5 + beta)``, computed in log space.

    :param q_values: Q-values, shape (..., n_actions), a NumPy array or a tensor
    :param feedback_log_probs: log of the probability that each action is optimal, same shape;
        ``None`` stands for no feedback (a uniform factor, so the result is the Boltzmann distribution)
    :param temperature: Boltzmann temperature T > 0
    :param beta: clamping half-width in [0, 0.5]
    :return: normalised log-probabilities, same shape and type as ``q_values``
    """
    if not temperature > 0.0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    if not 0.0 <= beta <= 0.5:
        raise ValueError(f"beta must be in [0, 0.5], got {beta}")
    feedback = None if feedback_log_probs is None else _to_numpy(feedback_log_probs)
    return _like(_log_softmax(shaped_logits_np(_to_numpy(q_values), feedback, temperature, beta)), q_values)


def shaped_action_probs(
    q_values: ArrayOrTensor, feedback_probs: ArrayOrTensor, temperature: float, beta: float
) -> ArrayOrTensor:
    """
    The shaped action distribution of eq. 5: ``pi ∝ softmax(Q / T) * clamp(pi_F, 0.5 - beta, 0.5 + beta)``.

    Computed in log space in float64: no NaN or overflow for any finite Q and any T >= 1e-3.

    :param q_values: Q-values, shape (..., n_actions), a NumPy array or a tensor
    :param feedback_probs: probability that each action is optimal (pi_F), same shape, in [0, 1]
    :param temperature: Boltzmann temperature T > 0
    :param beta: clamping half-width in [0, 0.5]
    :return: the action probabilities, same shape and type as ``q_values``, summing to 1 over the last dimension
    """
    feedback = _to_numpy(feedback_probs)
    if np.any((feedback < 0.0) | (feedback > 1.0)) or np.isnan(feedback).any():
        raise ValueError("feedback_probs must be probabilities, in [0, 1]")
    with np.errstate(divide="ignore"):
        feedback_log_probs = np.log(np.maximum(feedback, _PROBABILITY_FLOOR))
    return _like(np.exp(shaped_log_probs(_to_numpy(q_values), feedback_log_probs, temperature, beta)), q_values)


def sample_from_logits(logits: np.ndarray) -> np.ndarray:
    """
    One action per row of ``logits`` (batch, n_actions), drawn with probabilities ``softmax(logits)`` by inverse
    transform sampling with NumPy's global generator (which SB3 seeds with the model's ``seed``).

    :param logits: unnormalised log-probabilities, at most 0 with some entry not far below (as those of
        ``shaped_logits_np``), so that ``exp`` neither overflows nor underflows a whole row
    :return: the actions, shape (batch,)
    """
    # (np.cumsum's own arithmetic, without its Python wrapper: this runs at every step)
    cumulative = np.add.accumulate(np.exp(logits), axis=-1)
    uniform = np.random.random(cumulative.shape[:-1])[..., None] * cumulative[..., -1:]
    return (cumulative > uniform).argmax(axis=-1)


def head_probabilities(logits: np.ndarray) -> np.ndarray:
    """
    Each head's probability that each action is optimal, ``sigmoid(logits)`` in float64, from the feedback
    network's logits (batch, n_heads, n_actions). Logits are clipped to [-80, 80]: probabilities stay exact down to
    about 1e-35, far below the clamping floor of ``shaped_logits_np``.
    """
    return 1.0 / (1.0 + np.exp(-clip(np.asarray(logits, dtype=np.float64), -80.0, 80.0)))


def ensemble_mean(head_probs: np.ndarray) -> np.ndarray:
    """pi_F (section 3.2): the mean over the heads (axis 1) of their probabilities of optimality."""
    # (np.mean's own arithmetic, a sum then a division, without its Python wrapper: this runs at every step)
    return np.add.reduce(head_probs, axis=1) / head_probs.shape[1]


def feedback_log_probs(logits: np.ndarray) -> np.ndarray:
    """log pi_F from the feedback network's logits (batch, n_heads, n_actions): shape (batch, n_actions)."""
    return np.log(ensemble_mean(head_probabilities(logits)))


def consistency_log_likelihood(logits: th.Tensor, labels: th.Tensor, consistency: float | th.Tensor) -> th.Tensor:
    """
    The log-likelihood of each label under the noise model of eq. 2-3 (elementwise, the negative of its loss):
    ``log(y C^h (1 - C)^(1 - h) + (1 - y) C^(1 - h) (1 - C)^h)`` with ``y = sigmoid(logits)``, computed from the
    logits with log-sum-exp, so it is finite for any finite logits.

    :param logits: logits of the probability of optimality of the labelled actions, any shape
    :param labels: feedback h in {0, 1}, broadcastable to ``logits``
    :param consistency: C in [0, 1], the probability that a label is right: one value, or a tensor of values in
        [0, 1] broadcastable to ``logits`` (one per label's trainer)
    :return: the log-likelihoods, of the broadcast shape
    """
    if isinstance(consistency, th.Tensor):
        consistency = consistency.to(logits.dtype)
        log_c_t, log_not_c_t = th.log(consistency), th.log1p(-consistency)
    else:
        check_consistency(consistency)
        log_c = math.log(consistency) if consistency > 0.0 else -math.inf
        log_not_c = math.log1p(-consistency) if consistency < 1.0 else -math.inf
        log_c_t = th.full((), log_c, dtype=logits.dtype, device=logits.device)
        log_not_c_t = th.full((), log_not_c, dtype=logits.dtype, device=logits.device)
    # log c_h = log P(h | optimal): log C if h = 1 else log(1 - C); log P(h | not optimal) = log(1 - c_h)
    positive = labels > 0.5
    log_c_h = th.where(positive, log_c_t, log_not_c_t)
    log_not_c_h = th.where(positive, log_not_c_t, log_c_t)
    log_y = F.logsigmoid(logits)
    # log(1 - y) = log_y - logits
    return th.logaddexp(log_c_h + log_y, log_not_c_h + (log_y - logits))


def consistency_loss(
    logits: th.Tensor, labels: th.Tensor, consistency: float | th.Tensor, weights: th.Tensor | None = None
) -> th.Tensor:
    """
    The noisy-label loss of eq. 2-3, averaged over the batch: the mean of ``-consistency_log_likelihood``.

    It is the binary cross-entropy at C = 1, the cross-entropy with flipped labels at C = 0 and a constant
    (log 2) at C = 0.5.

    :param logits: logits of the probability of optimality of the labelled actions, any shape
    :param labels: feedback h in {0, 1}, broadcastable to ``logits``
    :param consistency: C in [0, 1] (one value, or one per label, see ``consistency_log_likelihood``)
    :param weights: a weight per term (broadcastable to ``logits``; e.g. each head's bootstrap view of the labels):
        the result is the mean of ``weight * loss``
    :return: the mean loss (a scalar tensor)
    """
    log_likelihood = consistency_log_likelihood(logits, labels, consistency)
    if weights is not None:
        return -(log_likelihood * weights).mean()
    return -log_likelihood.mean()
