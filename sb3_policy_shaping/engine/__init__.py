"""
The seed-batched experiment engine: K runs of the paper's protocol trained in lockstep in one process
(``train_in_lockstep``), every network and optimiser state stacked over runs, the environments stepped as a batch
(``sb3_policy_shaping.envs.BatchedSparseReacher``); the gradient steps of the Double DQN and of the feedback
networks, the schedules and the action distributions are checked against the SB3 classes' own. ``sweep --engine
batched`` (the default) trains its runs with it; ``device="cuda"`` puts the stacked networks on a GPU.
"""

from sb3_policy_shaping.engine.lockstep import (
    LockstepResult,
    action_logits,
    check_engine_device,
    check_lockstep_models,
    train_in_lockstep,
)
from sb3_policy_shaping.engine.stacked import StackedAdam, StackedEnsemble, StackedMLP, clip_grad_norm_per_run
from sb3_policy_shaping.engine.steps import double_dqn_losses, feedback_losses, human_reward_losses

__all__ = [
    "LockstepResult",
    "StackedAdam",
    "StackedEnsemble",
    "StackedMLP",
    "action_logits",
    "check_engine_device",
    "check_lockstep_models",
    "clip_grad_norm_per_run",
    "double_dqn_losses",
    "feedback_losses",
    "human_reward_losses",
    "train_in_lockstep",
]
