"""
What the batched engine implements, in one table (``ENGINE_SUPPORT``): for every setting of the models it trains,
whether each run's own value is read, whether the runs of a batch must share it, and which values it implements.
``check_batchable`` (built models, as ``train_in_lockstep`` gets them) and ``check_batchable_arguments`` (the
arguments a model would be built with, as a sweep's run gives them) refuse anything else with a ``ValueError``
that names the setting: such runs go through the SB3 classes' own ``learn``.
"""

import dataclasses
import functools
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import Wrapper
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.type_aliases import TrainFreq
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn

from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
from sb3_policy_shaping.envs import SPARSE_REACHER_ID
from sb3_policy_shaping.envs.batched_gym import batchable_env_problem
from sb3_policy_shaping.envs.batched_reacher import SPARSE_REACHER_EPISODE_STEPS
from sb3_policy_shaping.envs.sparse_reacher import DiscreteSparseReacherEnv
from sb3_policy_shaping.ps_dqn import PolicyShapingDQN
from sb3_policy_shaping.tamer_dqn import TamerDQN
from sb3_policy_shaping.teachers import CallableTeacher, NoisyTeacher, PeriodicTeacher, QValueOracle, as_teacher

#: The algorithms of the engine (those classes exactly: a subclass may change anything) by their kind
ALGORITHMS: dict[type, str] = {BoltzmannDQN: "dqn", PolicyShapingDQN: "dps", TamerDQN: "tamer"}
FEEDBACK = frozenset({"dps", "tamer"})
EVERY_ALGORITHM = frozenset(ALGORITHMS.values())
#: The wrappers SB3 and ``gymnasium.make`` put around the environment, which change none of its steps
PLAIN_WRAPPERS = (Monitor, TimeLimit, OrderEnforcing, PassiveEnvChecker)
#: Keyword arguments of the environment that change none of its steps
PLAIN_ENV_KWARGS = frozenset({"render_mode"})
#: The teachers the engine asks as ``learn`` asks them: labelling every step they are asked about, on time
PLAIN_TEACHERS = (QValueOracle, CallableTeacher)
#: Adam's keyword arguments as the stacked Adam implements them (the others only choose torch's kernels)
ADAM_DEFAULTS = {"betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0.0, "amsgrad": False, "maximize": False}
ADAM_KERNELS = frozenset({"fused", "foreach"})


@dataclasses.dataclass(frozen=True)
class Support:
    """
    How the batched engine treats one setting.

    :param scope: ``"per-run"`` (each model's own value is read), ``"shared"`` (the runs of a batch must have the
        same value: the first model's is read) or ``"ignored"`` (it changes nothing the engine computes)
    :param implements: the values the engine implements, in words (for the error messages)
    :param read: the setting's value on a built model (``None``: not read, the settings ignored and the teachers,
        which ``check_teachers`` checks)
    :param accepts: whether the engine implements a value (``None``: every value the algorithm takes)
    :param source: where whoever builds a model gives it: ``"argument"`` (a keyword argument of the algorithm, or
        ``policy``, ``env``), ``"policy_kwargs"`` (a key of ``policy_kwargs``) or ``"model"`` (nowhere: the state of
        the model)
    :param algorithms: the kinds of algorithm that have it
    """

    scope: str
    implements: str
    read: Callable[[Any], Any] | None
    accepts: Callable[[Any], bool] | None = None
    source: str = "argument"
    algorithms: frozenset[str] = EVERY_ALGORITHM


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _is_int(value: Any, low: int) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) and bool(value >= low)


def _train_freq_in_steps(value: Any) -> bool:
    if isinstance(value, TrainFreq):
        return value.unit.value == "step" and _is_int(value.frequency, 1)
    if isinstance(value, (tuple, list)) and len(value) == 2:
        return value[1] == "step" and _is_int(value[0], 1)
    return _is_int(value, 1)


def _stacked_adam_implements(kwargs: Mapping[str, Any] | None) -> bool:
    for key, value in dict(kwargs or {}).items():
        if key not in ADAM_KERNELS and (key not in ADAM_DEFAULTS or _normalised(value) != ADAM_DEFAULTS[key]):
            return False
    return True


def _normalised(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def _policy_name(model: Any) -> Any:
    # (the algorithm's own MlpPolicy: the networks the engine stacks, and its action distribution)
    return "MlpPolicy" if type(model.policy) is type(model).policy_aliases["MlpPolicy"] else type(model.policy)


def engine_env(model: Any) -> Any:
    """The model's environment as the engine sees it: ``SPARSE_REACHER_ID`` where it is that env as registered."""
    venv = model.env
    if type(venv) is not DummyVecEnv or len(venv.envs) != 1:
        return venv
    env = venv.envs[0]
    spec = env.unwrapped.spec
    wrappers, inner = [], env
    while isinstance(inner, Wrapper):
        wrappers.append(type(inner))
        inner = inner.env
    extra_wrappers = [wrapper.__name__ for wrapper in wrappers if wrapper not in PLAIN_WRAPPERS]
    kwargs = {key: value for key, value in (spec.kwargs if spec is not None else {}).items() if key not in PLAIN_ENV_KWARGS}
    episode_steps = env.spec.max_episode_steps if env.spec is not None else None
    if (
        spec is not None
        and spec.id == SPARSE_REACHER_ID
        and type(env.unwrapped) is DiscreteSparseReacherEnv
        and not kwargs
        and episode_steps == SPARSE_REACHER_EPISODE_STEPS
        and not extra_wrappers
    ):
        return SPARSE_REACHER_ID
    if (
        spec is not None
        and spec.id != SPARSE_REACHER_ID
        and not kwargs
        and not extra_wrappers
        and episode_steps == gym.spec(spec.id).max_episode_steps
        and engine_env_problem(spec.id) is None
    ):
        return spec.id  # (any other env as registered: stepped in copies, BatchedGymEnv)
    name = spec.id if spec is not None else type(env.unwrapped).__name__
    return f"{name} (keyword arguments {kwargs}, {episode_steps} steps an episode, wrappers {extra_wrappers})"


@functools.lru_cache(maxsize=64)
def engine_env_problem(env_id: str) -> str | None:
    """Why the batched engine cannot run ``env_id`` as registered (``None``: it can); the env is made once to see."""
    if env_id == SPARSE_REACHER_ID:
        return None
    try:
        env = gym.make(env_id)
    except Exception as error:  # (an id that is not registered, or an env that cannot be made)
        return f"cannot be made ({type(error).__name__}: {error})"
    try:
        return batchable_env_problem(env.observation_space, env.action_space)
    finally:
        env.close()


def _dtype_of(model: Any) -> th.dtype:
    return next(model.q_net.parameters()).dtype


#: Every setting of the models the engine trains, and how it treats each: the settings of one batch are checked
#: against it before anything trains (``check_batchable``), a sweep's runs routed by it (``check_batchable_arguments``)
ENGINE_SUPPORT: dict[str, Support] = {
    # What is trained, on what, by whom
    "algorithm": Support(
        "shared",
        "BoltzmannDQN, PolicyShapingDQN and TamerDQN (those classes, not subclasses), one of them per batch",
        type,
        lambda cls: any(cls is algorithm for algorithm in ALGORITHMS),
    ),
    "policy": Support("shared", "the algorithm's own 'MlpPolicy'", _policy_name, lambda policy: policy == "MlpPolicy"),
    "n_envs": Support("shared", "one environment per model", lambda model: model.n_envs, lambda n: n == 1, "model"),
    "VecNormalize": Support(
        "shared",
        "none (the observations and rewards as the environment gives them)",
        lambda model: model.get_vec_normalize_env(),
        lambda vec_normalize: vec_normalize is None,
        "model",
    ),
    "env": Support(
        "shared",
        "a registered env as registered (no keyword arguments but render_mode, its own steps an episode, no "
        "wrappers but Monitor), in a DummyVecEnv, with Discrete actions and flat float32 Box observations: "
        f"{SPARSE_REACHER_ID!r} in one MuJoCo model (BatchedSparseReacher), any other in copies (BatchedGymEnv)",
        engine_env,
        lambda env: isinstance(env, str) and engine_env_problem(env) is None,
    ),
    "num_timesteps": Support(
        "shared", "models not trained yet (0)", lambda model: model.num_timesteps, lambda steps: steps == 0, "model"
    ),
    "feedback_buffer": Support(
        "shared",
        "an empty feedback buffer (every label comes from the teachers)",
        lambda model: len(model.feedback_buffer),
        lambda size: size == 0,
        "model",
        FEEDBACK,
    ),
    "dtype": Support(
        "shared",
        "float32 or float64 networks",
        _dtype_of,
        lambda dtype: dtype in (th.float32, th.float64),
        "model",
    ),
    "teachers": Support(
        "per-run",
        "one teacher per model, labelling every step it is asked about: a QValueOracle or a plain function "
        "(CallableTeacher), either one in a NoisyTeacher or not, and that in a PeriodicTeacher or not, every teacher "
        "of a batch labelling the same steps",
        None,
        algorithms=FEEDBACK,
    ),
    "seed": Support("per-run", "any seed (of the run's environment and random choices)", lambda model: model.seed),
    # The Double DQN (SB3's DQN, BoltzmannDQN's targets)
    "learning_rate": Support(
        "per-run", "a constant learning rate (a number, not a schedule)", lambda model: model.learning_rate, _is_number
    ),
    "buffer_size": Support("shared", "any size", lambda model: model.buffer_size),
    "learning_starts": Support("shared", "any number of steps", lambda model: model.learning_starts),
    "batch_size": Support("shared", "any size", lambda model: model.batch_size),
    "tau": Support("shared", "1.0 (hard target updates)", lambda model: model.tau, lambda tau: tau == 1.0),
    "gamma": Support("per-run", "any discount", lambda model: model.gamma),
    "train_freq": Support(
        "shared",
        "a frequency counted in steps (>= 1)",
        lambda model: model.train_freq,
        _train_freq_in_steps,
    ),
    "gradient_steps": Support(
        "shared",
        "a number of gradient steps >= 0 (not -1)",
        lambda model: model.gradient_steps,
        lambda steps: _is_int(steps, 0),
    ),
    # (n_steps and optimize_memory_usage choose the replay buffer: named first)
    "n_steps": Support("shared", "1 (one-step targets)", lambda model: model.n_steps, lambda n: n == 1),
    "optimize_memory_usage": Support(
        "shared", "False", lambda model: model.optimize_memory_usage, lambda optimize: optimize is False
    ),
    "replay_buffer_class": Support(
        "shared",
        "SB3's ReplayBuffer (None)",
        lambda model: model.replay_buffer_class,
        lambda cls: cls is None or cls is ReplayBuffer,
    ),
    "replay_buffer_kwargs": Support(
        "shared",
        "none (timeouts are not terminal: handle_timeout_termination=True)",
        lambda model: model.replay_buffer_kwargs,
        lambda kwargs: not kwargs or dict(kwargs) == {"handle_timeout_termination": True},
    ),
    "target_update_interval": Support("shared", "any interval", lambda model: model.target_update_interval),
    "temperature_initial": Support("per-run", "any temperature", lambda model: model.temperature_initial),
    "temperature_final": Support("per-run", "any temperature", lambda model: model.temperature_final),
    "temperature_decay": Support("per-run", "any time constant", lambda model: model.temperature_decay),
    "double_q": Support(
        "shared", "True (Double-DQN targets)", lambda model: model.double_q, lambda double_q: double_q is True
    ),
    "max_grad_norm": Support("per-run", "any norm", lambda model: model.max_grad_norm),
    "tensorboard_log": Support(
        "shared", "None (it writes no logs)", lambda model: model.tensorboard_log, lambda log: log is None
    ),
    # The Q-network (and the feedback network's activation and features extractor, which are the policy's)
    "net_arch": Support("shared", "any layer sizes", lambda model: model.policy.net_arch, source="policy_kwargs"),
    "activation_fn": Support(
        "shared",
        "nn.ReLU",
        lambda model: model.policy.activation_fn,
        lambda activation: activation is nn.ReLU,
        "policy_kwargs",
    ),
    "features_extractor_class": Support(
        "shared",
        "FlattenExtractor",
        lambda model: model.policy.features_extractor_class,
        lambda cls: cls is FlattenExtractor,
        "policy_kwargs",
    ),
    "features_extractor_kwargs": Support(
        "shared",
        "none",
        lambda model: model.policy.features_extractor_kwargs,
        lambda kwargs: not kwargs,
        "policy_kwargs",
    ),
    "normalize_images": Support(
        "ignored",
        "any value (the observations are no images)",
        None,
        source="policy_kwargs",
    ),
    "optimizer_class": Support(
        "shared",
        "th.optim.Adam",
        lambda model: model.policy.optimizer_class,
        lambda cls: cls is th.optim.Adam,
        "policy_kwargs",
    ),
    "optimizer_kwargs": Support(
        "shared",
        f"Adam's defaults {ADAM_DEFAULTS} (fused or foreach kernels or not)",
        lambda model: model.policy.optimizer_kwargs,
        _stacked_adam_implements,
        "policy_kwargs",
    ),
    # The feedback network and its schedule
    "attenuation": Support("per-run", "any attenuation", lambda model: model.attenuation, algorithms=FEEDBACK),
    "feedback_stop": Support("shared", "any number of steps", lambda model: model.feedback_stop, algorithms=FEEDBACK),
    "feedback_learning_rate": Support(
        "per-run", "any learning rate", lambda model: model.policy.feedback_learning_rate, algorithms=FEEDBACK
    ),
    "feedback_l2": Support("per-run", "any coefficient", lambda model: model.policy.feedback_l2, algorithms=FEEDBACK),
    "feedback_normalize_observations": Support(
        "shared", "True or False", lambda model: model.policy.feedback_normalize_observations, algorithms=FEEDBACK
    ),
    "feedback_net_arch": Support(
        "shared", "any layer sizes", lambda model: model.policy.feedback_net_arch, algorithms=FEEDBACK
    ),
    "feedback_batch_size": Support("shared", "any size", lambda model: model.feedback_batch_size, algorithms=FEEDBACK),
    "feedback_gradient_steps": Support(
        "shared", "any number", lambda model: model.feedback_gradient_steps, algorithms=FEEDBACK
    ),
    "feedback_gradient_steps_after_stop": Support(
        "shared", "any number, or None", lambda model: model.feedback_gradient_steps_after_stop, algorithms=FEEDBACK
    ),
    "feedback_train_freq": Support("shared", "any frequency", lambda model: model.feedback_train_freq, algorithms=FEEDBACK),
    "feedback_train_freq_after_stop": Support(
        "shared", "any frequency", lambda model: model.feedback_train_freq_after_stop, algorithms=FEEDBACK
    ),
    "feedback_query": Support(
        "shared",
        "'every_step' (the teacher asked about every step until feedback_stop), or 'auto' without a budget",
        lambda model: model.feedback_query,
        lambda query: query in ("every_step", "auto"),  # (a model keeps the strategy 'auto' stands for)
        algorithms=FEEDBACK,
    ),
    "feedback_budget": Support(
        "shared",
        "None (no budget)",
        lambda model: model.feedback_budget,
        lambda budget: budget is None,
        algorithms=FEEDBACK,
    ),
    "feedback_representation": Support(
        "shared",
        "'raw' (the observation)",
        lambda model: model.policy.feedback_representation,
        lambda representation: representation == "raw",
        algorithms=FEEDBACK,
    ),
    # Deep Policy Shaping's ensemble and noise model
    "consistency": Support(
        "per-run",
        "a number in [0, 1] (not 'auto')",
        lambda model: model.consistency,
        lambda consistency: _is_number(consistency),
        algorithms=frozenset({"dps"}),
    ),
    "consistency_prior": Support(
        "ignored",
        "any value (used by consistency='auto' only)",
        None,
        algorithms=frozenset({"dps"}),
    ),
    "n_feedback_heads": Support(
        "shared", "any number of heads", lambda model: model.policy.n_feedback_heads, algorithms=frozenset({"dps"})
    ),
    "feedback_head_arch": Support(
        "shared",
        "linear heads (None or [])",
        lambda model: model.policy.feedback_head_arch,
        lambda arch: not arch,
        algorithms=frozenset({"dps"}),
    ),
    "feedback_bootstrap": Support(
        "per-run", "any probability", lambda model: model.feedback_bootstrap, algorithms=frozenset({"dps"})
    ),
    "feedback_pseudo_labels": Support(
        "shared",
        "None (no pseudo-labels)",
        lambda model: model.feedback_pseudo_labels,
        lambda threshold: threshold is None,
        algorithms=frozenset({"dps"}),
    ),
    "feedback_positive_others_weight": Support(
        "shared",
        "0 (a label is about its action only)",
        lambda model: model.feedback_positive_others_weight,
        lambda weight: weight == 0,
        algorithms=frozenset({"dps"}),
    ),
    "feedback_pseudo_label_weight": Support(
        "ignored", "any value (used by feedback_pseudo_labels only)", None, algorithms=frozenset({"dps"})
    ),
    # What changes nothing the engine computes
    "verbose": Support("ignored", "any value (it prints nothing)", None),
    "stats_window_size": Support("ignored", "any value (it logs nothing)", None),
    "device": Support("ignored", "any device (train_in_lockstep's device decides)", None),
}

#: The settings that every run of a batch must share (the schedule of the lockstep)
SHARED_SETTINGS = tuple(name for name, support in ENGINE_SUPPORT.items() if support.scope == "shared")
#: The settings each run of a batch has its own value of
PER_RUN_SETTINGS = tuple(name for name, support in ENGINE_SUPPORT.items() if support.scope == "per-run")


def _shown(value: Any) -> str:
    return value.__name__ if isinstance(value, type) else repr(value)


def _refusal(name: str, value: Any) -> ValueError:
    return ValueError(
        f"{name}: the batched engine implements {ENGINE_SUPPORT[name].implements}; got {_shown(value)} "
        "(train such runs with their own learn(): --engine sb3)"
    )


def check_batchable(models: Sequence[Any], teachers: Sequence[Any] | None = None, steps: int | None = None) -> str:
    """
    The kind of algorithm of ``models`` ("dqn", "dps" or "tamer") if the batched engine implements everything they
    and their teachers are (``ENGINE_SUPPORT``), else a ``ValueError`` naming the first setting it does not (or that
    differs between runs where they must share it). Nothing is trained or changed.

    :param models: the models of one batch, built
    :param teachers: one teacher per model (the feedback algorithms; none for the Boltzmann DQN)
    :param steps: the steps the batch is to train (default: as many as the feedback lasts): the teachers are
        checked to label the same steps of it
    :return: the kind of algorithm
    """
    if not models:
        raise ValueError("models: give at least one model")
    for model in models:
        if not _accepted("algorithm", type(model)):
            raise _refusal("algorithm", type(model))
    kinds = {ALGORITHMS[type(model)] for model in models}
    if len(kinds) > 1:
        raise ValueError(f"algorithm: the batched engine implements one algorithm per batch; got {sorted(kinds)}")
    kind = kinds.pop()
    for name, support in ENGINE_SUPPORT.items():
        if support.read is None or name == "algorithm" or kind not in support.algorithms:
            continue
        values = [support.read(model) for model in models]
        for value in values:
            if support.accepts is not None and not support.accepts(value):
                raise _refusal(name, value)
        shown = {repr(value) for value in values}
        if support.scope == "shared" and len(shown) > 1:
            raise ValueError(f"{name}: the batched engine implements one value for every run of a batch; got {sorted(shown)}")
    if kind in FEEDBACK:
        first = models[0]
        asked = first.feedback_stop if steps is None else min(steps, first.feedback_stop)
        check_teachers(teachers, len(models), asked)
    elif teachers is not None:
        raise ValueError(f"teachers: the Boltzmann DQN learns from no teacher: give none; got {teachers!r}")
    return kind


def check_batchable_arguments(algorithm: type, arguments: Mapping[str, Any]) -> str:
    """
    The kind of ``algorithm`` if the batched engine implements a model built as ``algorithm(**arguments)``, else a
    ``ValueError`` naming the first argument it does not (or does not know: such runs go through the SB3 classes).
    An argument left out has its default, which the engine implements (a test checks); each key of
    ``policy_kwargs`` is an argument of its own. Nothing is built.

    :param algorithm: the class
    :param arguments: ``policy`` and ``env`` (a Gymnasium id), the keyword arguments and ``teacher`` (the
        feedback algorithms' teacher, checked as ``train_in_lockstep``'s)
    :return: the kind of algorithm
    """
    if not _accepted("algorithm", algorithm):
        raise _refusal("algorithm", algorithm)
    kind = ALGORITHMS[algorithm]
    apart = ("policy_kwargs", "teacher") if kind in FEEDBACK else ("policy_kwargs",)
    given = {(key, "argument"): value for key, value in arguments.items() if key not in apart}
    given.update({(key, "policy_kwargs"): value for key, value in dict(arguments.get("policy_kwargs") or {}).items()})
    for (name, source), value in given.items():
        support = ENGINE_SUPPORT.get(name)
        if support is None or support.source != source or name == "teachers" or kind not in support.algorithms:
            where = "a key of policy_kwargs" if source == "policy_kwargs" else "an argument"
            raise ValueError(
                f"{name}: the batched engine implements no such setting of {algorithm.__name__} ({where}); "
                f"got {_shown(value)} (see ENGINE_SUPPORT)"
            )
    # (in the table's order, as check_batchable names them)
    for name, support in ENGINE_SUPPORT.items():
        if (name, support.source) in given and support.scope != "ignored" and support.accepts is not None:
            value = given[name, support.source]
            if not support.accepts(value):
                raise _refusal(name, value)
    if kind in FEEDBACK and "teacher" in arguments:
        check_teachers([arguments["teacher"]], 1, 0)
    return kind


def check_teachers(teachers: Sequence[Any] | None, n_runs: int, asked: int) -> None:
    """
    A ``ValueError`` naming ``teachers`` unless the engine implements them (see ``ENGINE_SUPPORT["teachers"]``).

    :param teachers: one teacher per run
    :param n_runs: the number of runs
    :param asked: the steps every teacher is asked about
    """
    if teachers is None or len(teachers) != n_runs:
        raise ValueError(f"teachers: give one teacher per model ({n_runs})")
    for teacher in teachers:
        if labelling_teacher(teacher) is None:
            raise _refusal("teachers", teacher)
    steps = {tuple(labelled_steps(teacher, asked)) for teacher in teachers}
    if len(steps) > 1:
        raise ValueError(
            "teachers: the batched engine implements a batch whose teachers label the same steps (every teacher a "
            f"PeriodicTeacher of one period and phase, or none); got {list(teachers)!r}"
        )


def labelling_teacher(teacher: Any) -> Any:
    """
    The teacher the engine asks about each labelled step (the one a ``PeriodicTeacher`` wraps, else ``teacher``),
    or ``None`` where the engine does not implement ``teacher``.
    """
    if type(teacher) is PeriodicTeacher:
        teacher = teacher.teacher
    try:
        teacher = as_teacher(teacher)
    except TypeError:
        return None
    inner = teacher.teacher if type(teacher) is NoisyTeacher else teacher
    return teacher if any(type(inner) is plain for plain in PLAIN_TEACHERS) else None


def labelled_steps(teacher: Any, asked: int) -> np.ndarray:
    """The steps among the first ``asked`` that ``teacher`` labels (every one, but those a ``PeriodicTeacher`` skips)."""
    if type(teacher) is PeriodicTeacher:
        return teacher.labelled_steps(asked)
    return np.arange(asked)


def _accepted(name: str, value: Any) -> bool:
    """Whether the engine implements ``value`` of setting ``name`` (every value where the table gives no test)."""
    accepts = ENGINE_SUPPORT[name].accepts
    return accepts is None or accepts(value)
