"""The paper's metric: the cumulative environment reward at every time step of training, and its area."""

from typing import Any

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
        self._episode_return: np.ndarray | None = None
        #: The return of every episode that ended, in the order they ended (over the environments of a VecEnv), and
        #: the step (1-based, of the run) at which each ended
        self.episode_returns: list[float] = []
        self.episode_ends: list[int] = []

    def _on_step(self) -> bool:
        rewards = np.asarray(self.locals["rewards"], dtype=np.float64).reshape(-1)
        self._rewards.append(float(np.sum(rewards)))
        dones = self.locals.get("dones")
        if dones is not None:
            if self._episode_return is None or len(self._episode_return) != len(rewards):
                self._episode_return = np.zeros(len(rewards))
            self._episode_return += rewards
            ended = np.asarray(dones, dtype=bool).reshape(-1)
            self.episode_returns.extend(self._episode_return[ended].tolist())
            self.episode_ends.extend([len(self._rewards)] * int(ended.sum()))
            self._episode_return[ended] = 0.0
        return True

    @property
    def rewards(self) -> np.ndarray:
        """Reward of each step, in order."""
        return np.asarray(self._rewards, dtype=np.float64)

    @property
    def cumulative_rewards(self) -> np.ndarray:
        """Cumulative reward at each step: the curve of the paper's figures."""
        return np.cumsum(self.rewards)


#: The bins of a run's learning curve in episodes (``episode_summary``)
EPISODE_CURVE_BINS = 50


def episode_summary(
    episode_returns: list[float] | np.ndarray, episode_ends: list[int] | np.ndarray | None = None, steps: int | None = None
) -> dict[str, Any]:
    """
    A run's episodes: how many ended, their mean return over the whole run (the area under the learning curve in
    episodes: the measure of tasks whose reward comes at every step, where the cumulative reward says little), the
    mean return of the last tenth of them and, given when each ended and the run's steps, the learning curve
    (``episode_curve``: the mean return of the episodes that ended in each of ``EPISODE_CURVE_BINS`` spans of steps,
    ``None`` where none did).
    """
    returns = np.asarray(episode_returns, dtype=np.float64)
    if len(returns) == 0:
        summary: dict[str, Any] = {"episodes": 0, "mean_episode_return": float("nan"), "last_episode_returns": float("nan")}
    else:
        last = returns[-max(1, len(returns) // 10) :]
        summary = {
            "episodes": len(returns),
            "mean_episode_return": float(returns.mean()),
            "last_episode_returns": float(last.mean()),
        }
    if episode_ends is not None and steps:
        edges = np.linspace(0, steps, EPISODE_CURVE_BINS + 1)
        bins = np.clip(np.searchsorted(edges, np.asarray(episode_ends), side="left") - 1, 0, EPISODE_CURVE_BINS - 1)
        means: list[float | None] = []
        for index in range(EPISODE_CURVE_BINS):
            inside = returns[bins == index]
            means.append(float(inside.mean()) if len(inside) else None)
        summary["episode_curve"] = {"steps": edges[1:].round().astype(int).tolist(), "mean_return": means}
    return summary


def area_under_curve(cumulative_rewards: np.ndarray) -> float:
    """
    Area under the cumulative-reward curve: its sum over the time steps, as the paper's tables use.

    :param cumulative_rewards: cumulative reward at every time step
    """
    return float(np.sum(np.asarray(cumulative_rewards, dtype=np.float64)))
