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
        self._episode_return: np.ndarray | None = None
        #: The return of every episode that ended, in the order they ended (over the environments of a VecEnv)
        self.episode_returns: list[float] = []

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


def episode_summary(episode_returns: list[float] | np.ndarray) -> dict[str, float]:
    """
    A run's episodes: how many ended, their mean return over the whole run (the area under the learning curve in
    episodes: the measure of tasks whose reward comes at every step, where the cumulative reward says little) and
    the mean return of the last tenth of them.
    """
    returns = np.asarray(episode_returns, dtype=np.float64)
    if len(returns) == 0:
        return {"episodes": 0, "mean_episode_return": float("nan"), "last_episode_returns": float("nan")}
    last = returns[-max(1, len(returns) // 10) :]
    return {"episodes": len(returns), "mean_episode_return": float(returns.mean()), "last_episode_returns": float(last.mean())}


def area_under_curve(cumulative_rewards: np.ndarray) -> float:
    """
    Area under the cumulative-reward curve: its sum over the time steps, as the paper's tables use.

    :param cumulative_rewards: cumulative reward at every time step
    """
    return float(np.sum(np.asarray(cumulative_rewards, dtype=np.float64)))
