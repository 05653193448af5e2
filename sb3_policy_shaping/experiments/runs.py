"""One training run of the paper's protocol: an algorithm, a seed, a teacher of correctness P, a budget."""

import copy
import dataclasses
import json
import pathlib
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_policy_shaping import paper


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
    :param experiment: the experiment of a sweep it belongs to ("best", "average"), if any
    :param setting: index of its hyper-parameter setting in the experiment
    :param teacher: how the simulated teacher departs from the bundled oracle flipped with probability 1 - P
        (see ``build_teacher``): ``panel`` (a list of correctness values: a ``TeacherPanel`` of noisy oracles, taking
        turns), ``rationality`` (a ``BoltzmannRationalTeacher`` instead of the flips), ``sparse_rate``
        (``SparseTeacher``), ``label_every`` (``PeriodicTeacher``: one label every so many steps),
        ``delay_steps`` and ``jitter_steps`` (``DelayedTeacher``), ``credit_delay`` (the agent's guess of the
        delay, ``TeacherFeedbackCallback``), ``oracle`` (the path of a saved SB3 model with Q-values to use as the
        oracle instead of the bundled one, see ``load_oracle``), ``oracle_tolerance`` (the oracle's relative
        tolerance: 0.025 by default, the paper's; 0: its greedy actions only), ``advice`` (``True``: an
        ``AdviceTeacher`` instead of the flips, naming an optimal action with probability P at each step asked about;
        ``"with_labels"``: one that also labels the action taken, flipped with probability 1 - P),
        ``advice_others_weight`` (its ``others_weight``: the weight of the label "not optimal" of each action it
        did not name; default 0.5)
    :param env_kwargs: keyword arguments of ``gym.make(env_id, ...)``
    """

    algorithm: str
    seed: int
    steps: int = paper.STEPS
    correctness: float = 1.0
    feedback_stop: int = paper.FEEDBACK_STOP
    hyperparameters: tuple[tuple[str, Any], ...] = ()
    env_id: str = "DiscreteSparseReacher-v0"
    tensorboard_log: str | None = None
    experiment: str = ""
    setting: int = 0
    teacher: tuple[tuple[str, Any], ...] = ()
    env_kwargs: tuple[tuple[str, Any], ...] = ()

    @property
    def run_id(self) -> str:
        """A name unique within a sweep, safe as a file name."""
        prefix = f"{self.experiment}-" if self.experiment else ""
        return f"{prefix}{self.algorithm}-P{self.correctness:g}-setting{self.setting}-seed{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["hyperparameters"] = dict(self.hyperparameters)
        data["teacher"] = dict(self.teacher)
        data["env_kwargs"] = dict(self.env_kwargs)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RunSpec":
        data = dict(data)
        data["hyperparameters"] = tuple(sorted(dict(data.get("hyperparameters", {})).items()))
        data["teacher"] = tuple(sorted(dict(data.get("teacher", {})).items()))
        data["env_kwargs"] = tuple(sorted(dict(data.get("env_kwargs", {})).items()))
        return cls(**data)


@dataclasses.dataclass
class RunResult:
    spec: RunSpec
    cumulative_rewards: np.ndarray
    wall_time: float
    model: Any = None
    #: What the run's feedback was: labels, queries, the consistency estimates (``consistency="auto"``), the
    #: measured correctness of a Boltzmann-rational teacher
    feedback: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: The return of every episode that ended, in order, and the step at which each ended
    episode_returns: list[float] = dataclasses.field(default_factory=list)
    episode_ends: list[int] = dataclasses.field(default_factory=list)

    @property
    def auc(self) -> float:
        from sb3_policy_shaping.experiments.monitoring import area_under_curve

        return area_under_curve(self.cumulative_rewards)

    @property
    def final_reward(self) -> float:
        return float(self.cumulative_rewards[-1]) if len(self.cumulative_rewards) else 0.0


def algorithm_registry() -> dict[str, tuple[str, type[BaseAlgorithm], bool]]:
    """``key -> (display name, class, uses feedback)`` for the algorithms runs can use."""
    from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
    from sb3_policy_shaping.boltzmann_qrdqn import BoltzmannQRDQN
    from sb3_policy_shaping.ps_dqn import PolicyShapingDQN
    from sb3_policy_shaping.ps_qrdqn import PolicyShapingQRDQN
    from sb3_policy_shaping.tamer_dqn import TamerDQN

    registry: dict[str, tuple[str, type[BaseAlgorithm], bool]] = {
        "dqn": ("DQN (Boltzmann)", BoltzmannDQN, False),
        "dps": ("DPS", PolicyShapingDQN, True),
        "tamer": ("DQN-TAMER", TamerDQN, True),
        "qrdqn": ("QR-DQN (Boltzmann)", BoltzmannQRDQN, False),
        "ps_qrdqn": ("DPS on QR-DQN", PolicyShapingQRDQN, True),
    }
    return registry


def parse_hyperparameters(pairs: list[str], option: str = "--hp") -> dict[str, Any]:
    """
    ``NAME=VALUE`` pairs (the ``--hp`` options of the command line and the benchmarks) as a dict; a value is read
    as JSON where it can be (numbers, lists, ``true``, ``null``, objects), else kept as a string.

    :param pairs: the pairs
    :param option: the option's name, for the error message
    """
    values: dict[str, Any] = {}
    for pair in pairs:
        name, separator, text = pair.partition("=")
        if not separator or not name:
            raise ValueError(f"{option}: expected NAME=VALUE, got {pair!r}")
        try:
            values[name] = json.loads(text)
        except json.JSONDecodeError:
            values[name] = text
    return values


TEACHER_OPTIONS = (
    "panel",
    "rationality",
    "sparse_rate",
    "label_every",
    "delay_steps",
    "jitter_steps",
    "credit_delay",
    "oracle",
    "oracle_tolerance",
    "advice",
    "advice_others_weight",
)


def load_q_model(path: str | pathlib.Path) -> BaseAlgorithm:
    """
    A saved SB3 model with Q-values, whatever its class: SB3's ``DQN``, sb3-contrib's ``QRDQN``, or one of this
    package's algorithms.

    :param path: its ``.zip`` file
    """
    from sb3_contrib import QRDQN
    from stable_baselines3 import DQN

    if not pathlib.Path(path).is_file():
        raise ValueError(f"oracle: no saved model at {str(path)!r} (an SB3 DQN, QR-DQN or this package's, .zip)")
    errors = []
    classes: list[type[BaseAlgorithm]] = [DQN, QRDQN, *(entry[1] for entry in algorithm_registry().values())]
    for cls in classes:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return cls.load(path, device="cpu")
        except Exception as error:  # (the next class may be the one it was saved by)
            errors.append(f"{cls.__name__}: {type(error).__name__}")
    raise ValueError(f"oracle: {str(path)!r} is not a saved DQN, QR-DQN or model of this package ({'; '.join(errors)})")


def check_oracle_spaces(oracle: Any, observation_space: Any, action_space: Any, env_id: str) -> None:
    """An oracle must label the env's observations and actions: the same observation shape and number of actions."""
    oracle_n = getattr(oracle.model.action_space, "n", None)
    if oracle.observation_space.shape != observation_space.shape or oracle_n != getattr(action_space, "n", None):
        raise ValueError(
            f"oracle: its spaces (observations {oracle.observation_space.shape}, {oracle_n} actions) do not match "
            f"{env_id!r}'s (observations {observation_space.shape}, {getattr(action_space, 'n', action_space)} actions)"
        )


def load_oracle(spec: RunSpec) -> Any:
    """
    The oracle of a run's teacher: the one bundled for its env, or the saved model of its ``oracle`` option (any SB3
    model with Q-values, ``load_q_model``), with the paper's 2.5% rule or the ``oracle_tolerance`` option (0: the
    oracle's greedy actions only).
    """
    from sb3_policy_shaping import paper
    from sb3_policy_shaping.teachers import QValueOracle
    from sb3_policy_shaping.teachers.oracles import load_bundled_oracle

    options = dict(spec.teacher)
    tolerance = options.get("oracle_tolerance", paper.ORACLE_TOLERANCE)
    path = options.get("oracle")
    if path is None:
        return load_bundled_oracle(spec.env_id, tolerance=tolerance)
    return QValueOracle(load_q_model(path), tolerance=tolerance)


def make_env(spec: RunSpec) -> Any:
    """The run's environment: its id (as SB3 makes it) or, with ``env_kwargs``, ``gym.make(env_id, **env_kwargs)``."""
    if not spec.env_kwargs:
        return spec.env_id
    import gymnasium as gym

    return gym.make(spec.env_id, **dict(spec.env_kwargs))


def check_env(env_id: str, env_kwargs: dict[str, Any] | None = None) -> Any:
    """
    The env a run would train on, made once to check it (a registered id, ``Discrete`` actions, a flat ``Box``
    observation), closed; errors name ``--env`` or ``--env-kwargs``.

    :return: its observation and action spaces
    """
    import gymnasium as gym
    from gymnasium import spaces

    try:
        gym.spec(env_id)
    except gym.error.Error as error:
        raise ValueError(f"--env: {error}") from None
    try:
        env = gym.make(env_id, **(env_kwargs or {}))
    except (gym.error.Error, TypeError, ValueError) as error:
        raise ValueError(f"--env-kwargs: cannot make {env_id!r} with {env_kwargs or {}}: {error}") from None
    try:
        if not isinstance(env.action_space, spaces.Discrete):
            raise ValueError(f"--env: {env_id!r} has {env.action_space} actions; the algorithms need Discrete actions")
        space = env.observation_space
        if not (isinstance(space, spaces.Box) and len(space.shape) == 1):
            raise ValueError(f"--env: {env_id!r} has {space} observations; the command line needs a flat Box")
        return space, env.action_space
    finally:
        env.close()


def build_teacher(spec: RunSpec, oracle: Any) -> Any:
    """
    The simulated teacher of a run: the oracle flipped with probability ``1 - spec.correctness``, or what
    ``spec.teacher`` says (see ``RunSpec``), each seeded from the run's seed.

    :param spec: the run
    :param oracle: the oracle (a ``QValueOracle``; the run's ``oracle`` option is read by ``load_oracle``, which
        gives it)
    """
    from sb3_policy_shaping.teachers import (
        AdviceTeacher,
        BoltzmannRationalTeacher,
        DelayedTeacher,
        NoisyTeacher,
        PeriodicTeacher,
        SparseTeacher,
        TeacherPanel,
    )

    options = dict(spec.teacher)
    unknown = sorted(set(options) - set(TEACHER_OPTIONS))
    if unknown:
        raise ValueError(f"teacher: unknown option {unknown[0]!r} (known: {', '.join(TEACHER_OPTIONS)})")
    if "panel" in options:
        # (trainer0, trainer1, ... in the order given)
        teacher: Any = TeacherPanel(
            [NoisyTeacher(oracle, correctness=p, seed=spec.seed * 100 + index) for index, p in enumerate(options["panel"])]
        )
    elif "rationality" in options:
        teacher = BoltzmannRationalTeacher(oracle, options["rationality"], seed=spec.seed)
    elif options.get("advice"):
        labels = options["advice"] == "with_labels"
        others = {"others_weight": options["advice_others_weight"]} if "advice_others_weight" in options else {}
        teacher = AdviceTeacher(oracle, correctness=spec.correctness, labels=labels, seed=spec.seed, **others)
    else:
        teacher = NoisyTeacher(oracle, correctness=spec.correctness, seed=spec.seed)
    if "sparse_rate" in options:
        teacher = SparseTeacher(teacher, options["sparse_rate"], seed=spec.seed + 1)
    if "label_every" in options:
        teacher = PeriodicTeacher(teacher, options["label_every"])
    if "delay_steps" in options:
        teacher = DelayedTeacher(teacher, options["delay_steps"], options.get("jitter_steps", 0), seed=spec.seed + 2)
    return teacher


def train_run(spec: RunSpec, keep_model: bool = False) -> RunResult:
    """
    Train one run (one torch thread) and return its cumulative reward at every step.

    :param spec: the run
    :param keep_model: return the trained model too (``result.model``)
    """
    import torch as th

    from sb3_policy_shaping.experiments.monitoring import RewardCurveCallback

    th.set_num_threads(1)
    model, teacher, callbacks = make_model(spec)
    curve = RewardCurveCallback()
    start = time.perf_counter()
    model.learn(spec.steps, callback=[curve, *callbacks], tb_log_name=spec.run_id)
    wall_time = time.perf_counter() - start
    return RunResult(
        spec,
        curve.cumulative_rewards,
        wall_time,
        model if keep_model else None,
        feedback_summary(model, teacher),
        curve.episode_returns,
        curve.episode_ends,
    )


def make_model(spec: RunSpec, **overrides: Any) -> tuple[Any, Any, list[Any]]:
    """
    The model of a run (not trained yet), its teacher (``None`` without feedback) and the callbacks its ``learn``
    needs (a ``TeacherFeedbackCallback`` when the agent guesses a delay).

    :param spec: the run
    :param overrides: keyword arguments of the algorithm that take precedence over the run's hyper-parameters
    """
    from sb3_policy_shaping.common.callbacks import TeacherFeedbackCallback

    _, algorithm, uses_feedback = algorithm_registry()[spec.algorithm]
    kwargs: dict[str, Any] = copy.deepcopy(dict(spec.hyperparameters))  # an algorithm may change what it is given
    kwargs.update(overrides)
    callbacks: list[Any] = []
    teacher = None
    if uses_feedback:
        teacher = build_teacher(spec, load_oracle(spec))
        credit_delay = dict(spec.teacher).get("credit_delay")
        if credit_delay is None:
            kwargs["teacher"] = teacher
        else:
            callbacks.append(TeacherFeedbackCallback(teacher, spec.feedback_stop, credit_delay=credit_delay))
        kwargs["feedback_stop"] = spec.feedback_stop
        if "consistency" in algorithm_parameters(algorithm):
            kwargs.setdefault("consistency", spec.correctness)  # the paper: C = P
    model = algorithm("MlpPolicy", make_env(spec), seed=spec.seed, tensorboard_log=spec.tensorboard_log, **kwargs)
    return model, teacher, callbacks


def feedback_summary(model: Any, teacher: Any = None) -> dict[str, Any]:
    """What a trained model's feedback was (empty for an algorithm without feedback), and its teacher's accuracy."""
    buffer = getattr(model, "feedback_buffer", None)
    if buffer is None:
        return {}
    summary: dict[str, Any] = {"labels": len(buffer), "queries": model.query_schedule.queries}
    if getattr(model, "consistency_estimator", None) is not None:
        summary["consistency"] = model.consistency_estimates()
    while teacher is not None and not hasattr(teacher, "n_right") and hasattr(teacher, "teacher"):
        teacher = teacher.teacher  # (the wrapped teacher)
    if teacher is not None and hasattr(teacher, "n_right"):
        summary["teacher_correctness"] = float(teacher.correctness)
    return summary


def algorithm_parameters(algorithm: Callable[..., Any]) -> set[str]:
    """The names an algorithm's constructor takes (``kwargs`` included where it has one)."""
    import inspect

    return set(inspect.signature(algorithm).parameters)
