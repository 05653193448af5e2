"""The losses of one gradient step of K runs at once, each run's as its SB3 class computes it."""

import torch as th
from torch.nn import functional as F

from sb3_policy_shaping.common.shaping import consistency_log_likelihood, human_reward_target
from sb3_policy_shaping.engine.stacked import StackedEnsemble, StackedMLP


def double_dqn_losses(
    q_net: StackedMLP,
    q_net_target: StackedMLP,
    observations: th.Tensor,
    actions: th.Tensor,
    rewards: th.Tensor,
    next_observations: th.Tensor,
    dones: th.Tensor,
    gamma: th.Tensor,
) -> th.Tensor:
    """
    Each run's loss of ``BoltzmannDQN.train`` (SB3's DQN with a Double-DQN target): the Huber loss between
    ``Q(s, a)`` and ``r + (1 - done) gamma Q_target(s', argmax_a' Q(s', a'))``, averaged over the run's batch.

    :param observations: (K, batch, observation size), and ``next_observations`` alike
    :param actions: (K, batch, 1), integers
    :param rewards: (K, batch, 1); ``dones`` alike (1.0 where the episode terminated)
    :param gamma: discount of each run, shape (K,)
    :return: the losses, shape (K,): their sum has each run's gradient on its own weights
    """
    with th.no_grad():
        next_actions = q_net(next_observations).argmax(dim=2, keepdim=True)
        next_q_values = q_net_target(next_observations).gather(2, next_actions)
        targets = rewards + (1.0 - dones) * gamma.view(-1, 1, 1) * next_q_values
    current = q_net(observations).gather(2, actions.long())
    return F.smooth_l1_loss(current, targets, reduction="none").mean(dim=(1, 2))


def feedback_losses(
    ensemble: StackedEnsemble,
    observations: th.Tensor,
    actions: th.Tensor,
    labels: th.Tensor,
    consistency: th.Tensor,
    weights: th.Tensor,
) -> th.Tensor:
    """
    Each run's loss of ``PolicyShapingDQN.train_feedback``: the consistency loss (eq. 2-3) of every head on the
    labelled actions, weighted by the heads' bootstrap views, averaged over the run's batch and heads.

    :param observations: (K, batch, observation size)
    :param actions: (K, batch), integers
    :param labels: (K, batch)
    :param consistency: each label's C, broadcastable to (K, batch, 1)
    :param weights: bootstrap weights, (K, batch, n_heads)
    :return: the losses, shape (K,)
    """
    logits = ensemble(observations)
    index = actions.long()[:, :, None, None].expand(-1, -1, ensemble.n_heads, 1)
    labelled = logits.gather(3, index).squeeze(3)
    log_likelihood = consistency_log_likelihood(labelled, labels.unsqueeze(2), consistency)
    return -(log_likelihood * weights).mean(dim=(1, 2))


def human_reward_losses(
    ensemble: StackedEnsemble, observations: th.Tensor, actions: th.Tensor, labels: th.Tensor
) -> th.Tensor:
    """
    Each run's loss of ``TamerDQN.train_feedback``: the squared error of the human reward H(s, a) of the labelled
    actions against the label as a reward (+1 optimal, -1 not), averaged over the run's batch.

    :param ensemble: the runs' H networks (one head each)
    :param observations: (K, batch, observation size)
    :param actions: (K, batch), integers
    :param labels: (K, batch), 0 or 1
    :return: the losses, shape (K,)
    """
    predicted = ensemble(observations)[:, :, 0, :].gather(2, actions.long()[..., None]).squeeze(2)
    return F.mse_loss(predicted, human_reward_target(labels), reduction="none").mean(dim=1)
