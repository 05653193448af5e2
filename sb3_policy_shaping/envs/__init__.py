import gymnasium as gym

from sb3_policy_shaping.envs.batched_reacher import BatchedSparseReacher
from sb3_policy_shaping.envs.sparse_reacher import ACTION_NAMES, DiscreteSparseReacherEnv

SPARSE_REACHER_ID = "DiscreteSparseReacher-v0"


def register_envs() -> None:
    """Register ``DiscreteSparseReacher-v0`` with Gymnasium (done on ``import sb3_policy_shaping``)."""
    if SPARSE_REACHER_ID not in gym.registry:
        gym.register(
            id=SPARSE_REACHER_ID,
            entry_point="sb3_policy_shaping.envs.sparse_reacher:DiscreteSparseReacherEnv",
            max_episode_steps=50,
        )


__all__ = ["ACTION_NAMES", "SPARSE_REACHER_ID", "BatchedSparseReacher", "DiscreteSparseReacherEnv", "register_envs"]
