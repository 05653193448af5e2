"""
The seed-batched experiment engine: K runs of the paper's protocol trained in lockstep in one process
(``train_in_lockstep``), every network and optimiser state stacked over runs, the environments stepped as a batch
(``sb3_policy_shaping.envs.BatchedSparseReacher``); the gradient steps of the Double DQN and of the feedback
networks, the schedules and the action distributions are checked against the SB3 classes' own. ``sweep --engine
batched`` (the default) trains its runs with it; ``device="cuda"`` puts the stacked networks on a GPU. What it
implements is one table, ``ENGINE_SUPPORT``; ``check_batchable`` refuses anything else, naming the setting.
"""

from sb3_policy_shaping.engine.lockstep import LockstepResult, action_logits, check_engine_device, train_in_lockstep
from sb3_policy_shaping.engine.stacked import StackedAdam, StackedEnsemble, StackedMLP, clip_grad_norm_per_run
from sb3_policy_shaping.engine.steps import double_dqn_losses, feedback_losses, human_reward_losses
from sb3_policy_shaping.engine.support import ENGINE_SUPPORT, Support, check_batchable, check_batchable_arguments

__all__ = [
    "ENGINE_SUPPORT",
    "LockstepResult",
    "StackedAdam",
    "StackedEnsemble",
    "StackedMLP",
    "Support",
    "action_logits",
    "check_batchable",
    "check_batchable_arguments",
    "check_engine_device",
    "clip_grad_norm_per_run",
    "double_dqn_losses",
    "feedback_losses",
    "human_reward_losses",
    "train_in_lockstep",
]
