"""One training run of the paper's protocol: an algorithm, a seed, a teacher of correctness P, a budget."""

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """
    What one run is: everything needed to repeat it.

    :param algorithm: a key of ``algorithm_registry()`` ("dqn", "dps", ...)
    :param seed: seed of the agent and of the teacher's label noise
    :param steps: training steps
    :param correctness: P, the probability that a label of the simulated teacher is right
    :param feedback_stop: steps with feedback
    :param hyperparameters: extra keyword arguments of the algorithm (e.g. ``feedback_learning_rate``)
    :param env_id: the task
    :param tensorboard_log: TensorBoard folder, if any
    """

    algorithm: str
    seed: int
    steps: int = 100_000
    correctness: float = 1.0
    feedback_stop: int = 10_000
    hyperparameters: tuple[tuple[str, Any], ...] = ()
    env_id: str = "DiscreteSparseReacher-v0"
    tensorboard_log: str | None = None

    @property
    def name(self) -> str:
        return f"{self.algorithm}_P{self.correctness}_seed{self.seed}"


@dataclasses.dataclass
class RunResult:
    spec: RunSpec
    cumulative_rewards: np.ndarray
    wall_time: float

    @property
    def auc(self) -> float:
        from sb3_policy_shaping.common.monitoring import area_under_curve

        return area_under_curve(self.cumulative_rewards)

    @property
    def final_reward(self) -> float:
        return float(self.cumulative_rewards[-1]) if len(self.cumulative_rewards) else 0.0


def algorithm_registry() -> dict[str, tuple[str, Callable[..., Any], bool]]:
    """``key -> (display name, class, uses feedback)`` for the algorithms runs can use."""
    from sb3_policy_shaping import BoltzmannDQN, PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN

    registry: dict[str, tuple[str, Callable[..., Any], bool]] = {
        "dqn": ("DQN (Boltzmann)", BoltzmannDQN, False),
        "dps": ("DPS", PolicyShapingDQN, True),
        "tamer": ("DQN-TAMER", TamerDQN, True),
        # QR-DQN with Boltzmann exploration, without and with DPS (a PolicyShapingQRDQN with no teacher is the former)
        "qrdqn": ("QR-DQN (Boltzmann)", PolicyShapingQRDQN, False),
        "ps_qrdqn": ("DPS on QR-DQN", PolicyShapingQRDQN, True),
    }
    return registry


def train_run(spec: RunSpec) -> RunResult:
    """Train one run (one torch thread) and return its cumulative reward at every step."""
    import torch as th

    from sb3_policy_shaping.common.monitoring import RewardCurveCallback
    from sb3_policy_shaping.teachers import NoisyTeacher, load_reacher_oracle

    th.set_num_threads(1)
    _, algorithm, uses_feedback = algorithm_registry()[spec.algorithm]
    kwargs: dict[str, Any] = dict(spec.hyperparameters)
    if uses_feedback:
        kwargs["teacher"] = NoisyTeacher(load_reacher_oracle(), correctness=spec.correctness, seed=spec.seed)
        kwargs["feedback_stop"] = spec.feedback_stop
        if "consistency" in _parameters(algorithm):
            kwargs.setdefault("consistency", spec.correctness)  # the paper: C = P
    model = algorithm("MlpPolicy", spec.env_id, seed=spec.seed, tensorboard_log=spec.tensorboard_log, **kwargs)
    curve = RewardCurveCallback()
    start = time.perf_counter()
    model.learn(spec.steps, callback=curve, tb_log_name=spec.name)
    return RunResult(spec, curve.cumulative_rewards, time.perf_counter() - start)


def _parameters(algorithm: Callable[..., Any]) -> set[str]:
    import inspect

    return set(inspect.signature(algorithm).parameters)
