"""The paper's metric: the cumulative environment reward at every time step of training, and its area."""

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback


class RewardCurveCallback(BaseCallback):
    """
    Records the environment reward of every time step of training (summed over the environments of a VecEnv,
    one entry per ``env.step``), so that the cumulative reward curve and its area can be computed afterwards.

    :param verbose: verbosity level
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self._rewards: list[float] = []

    def _on_step(self) -> bool:
        self._rewards.append(float(np.sum(self.locals["rewards"])))
        return True

    @property
    def rewards(self) -> np.ndarray:
        """Reward of each step, in order."""
        return np.asarray(self._rewards, dtype=np.float64)

    @property
    def cumulative_rewards(self) -> np.ndarray:
        """Cumulative reward at each step: the curve of the paper's figures."""
        return np.cumsum(self.rewards)


def area_under_curve(cumulative_rewards: np.ndarray) -> float:
    """
    Area under the cumulative-reward curve: its sum over the time steps, as the paper's tables use.

    :param cumulative_rewards: cumulative reward at every time step
    """
    return float(np.sum(np.asarray(cumulative_rewards, dtype=np.float64)))
