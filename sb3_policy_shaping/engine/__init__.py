"""
The seed-batched experiment engine (issue 12, in progress): K runs of the paper's protocol trained in lockstep in
one process, every network and optimiser state stacked over runs. So far: the batched environment
(``sb3_policy_shaping.envs.BatchedSparseReacher``), the stacked networks and their Adam, and the gradient steps of
the Double DQN and of the feedback ensemble, each checked against the SB3 classes' own.
"""

from sb3_policy_shaping.engine.stacked import StackedAdam, StackedEnsemble, StackedMLP, clip_grad_norm_per_run
from sb3_policy_shaping.engine.steps import double_dqn_losses, feedback_losses

__all__ = [
    "StackedAdam",
    "StackedEnsemble",
    "StackedMLP",
    "clip_grad_norm_per_run",
    "double_dqn_losses",
    "feedback_losses",
]
