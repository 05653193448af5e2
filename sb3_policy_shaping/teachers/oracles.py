"""Simulated teachers: a Q-value oracle made from a trained agent, and label noise of a given correctness."""

import json
import pathlib
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from torch import nn

from sb3_policy_shaping import paper
from sb3_policy_shaping.checks import check_bool, check_consistency, check_non_negative, check_rate
from sb3_policy_shaping.numpy_twin import NumpyTwin, TwinnableNetwork
from sb3_policy_shaping.teachers.base import Teacher, as_teacher

ORACLE_DIR = pathlib.Path(__file__).parent / "data"
REACHER_ORACLE_PATH = ORACLE_DIR / "reacher_oracle.zip"
REACHER_ORACLE_CARD = ORACLE_DIR / "reacher_oracle.json"


def model_q_values(model: BaseAlgorithm, observations: np.ndarray | dict[str, np.ndarray]) -> th.Tensor:
    """
    Q-values of every action for a batch of observations, from an SB3 DQN-like model (DQN, QR-DQN, the
    algorithms of this package).

    :param model: the trained model
    :param observations: a batch of observations
    :return: Q-values, shape (batch, n_actions)
    """
    # (SB3's policies have no common interface for their Q-values: the known ones are looked up by name)
    policy: Any = model.policy
    obs_tensor, _ = policy.obs_to_tensor(observations)
    with th.no_grad():
        if hasattr(policy, "q_values"):
            return policy.q_values(obs_tensor)
        if hasattr(policy, "q_net"):
            return policy.q_net(obs_tensor)
        if hasattr(policy, "quantile_net"):
            return policy.quantile_net(obs_tensor).mean(dim=1)
    raise TypeError(f"cannot read Q-values from a {type(model).__name__}: it has no q_net or quantile_net")


class QValueOracle:
    """
    The paper's simulated teacher: labels an action optimal (1) when its Q-value is within ``tolerance`` of the best,
    ``Q(s, a) >= max_a' Q(s, a') - tolerance * |max_a' Q(s, a')|``, else 0.

    :param model: a trained SB3 model with Q-values (DQN, QR-DQN, ...)
    :param tolerance: relative tolerance (>= 0); the paper uses 2.5%
    """

    def __init__(self, model: BaseAlgorithm, tolerance: float = paper.ORACLE_TOLERANCE) -> None:
        if not isinstance(model.action_space, spaces.Discrete):
            raise ValueError(f"model: QValueOracle needs a Discrete action space, got {model.action_space}")
        self.model = model
        self.tolerance = check_non_negative(tolerance, "tolerance")
        self.observation_space = model.observation_space
        # A DQN's MLP Q-network on the CPU (the bundled oracle) answers through its NumPy twin: cheap labels
        q_net = getattr(model.policy, "q_net", None)
        self._q_twin = NumpyTwin(self._q_network) if isinstance(getattr(q_net, "q_net", None), nn.Sequential) else None

    def _q_network(self) -> TwinnableNetwork:
        policy: Any = self.model.policy  # (a DQN policy: checked in __init__)
        q_net = policy.q_net
        return q_net.features_extractor, self.observation_space, list(q_net.q_net)

    def q_values(self, observations: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """Q-values of the oracle's model, shape (batch, n_actions)."""
        if self._q_twin is not None and isinstance(observations, np.ndarray):
            q_values = self._q_twin(observations.reshape(-1, *(self.observation_space.shape or ())))
            if q_values is not None:
                return q_values.astype(np.float64)
        return model_q_values(self.model, observations).cpu().numpy()

    def optimal_actions(self, observations: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """Boolean mask (batch, n_actions) of the actions the oracle calls optimal."""
        return self.optimal_given(self.q_values(observations))

    def optimal_given(self, q_values: np.ndarray) -> np.ndarray:
        """Boolean mask (batch, n_actions) of the actions called optimal, given the oracle's Q-values."""
        best = q_values.max(axis=1, keepdims=True)
        return q_values >= best - self.tolerance * np.abs(best)

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        return self.label_given(self.q_values(observations), actions)

    def label_given(self, q_values: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The labels of ``actions`` given the oracle's Q-values of their observations (batch, n_actions)."""
        optimal = self.optimal_given(q_values)
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        if len(actions) != len(optimal):
            raise ValueError(f"got {len(actions)} actions for {len(optimal)} observations")
        return optimal[np.arange(len(actions)), actions].astype(np.float32)

    def __repr__(self) -> str:
        return f"QValueOracle({type(self.model).__name__}, tolerance={self.tolerance})"


class NoisyTeacher:
    """
    Flips each label of ``teacher`` with probability ``1 - correctness``, independently and reproducibly
    (its own random generator, seeded by ``seed``).

    :param teacher: the teacher whose labels are corrupted
    :param correctness: P, the probability that a label is kept, in [0, 1]
    :param seed: seed of the flips
    """

    def __init__(self, teacher: Teacher | Any, correctness: float = 1.0, seed: int | None = None) -> None:
        self.teacher = as_teacher(teacher)
        self.correctness = check_consistency(correctness, "correctness")
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.observation_space = getattr(self.teacher, "observation_space", None)

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        labels = np.asarray(self.teacher.label(observations, actions), dtype=np.float32).reshape(-1)
        return np.where(self.flips(len(labels)), 1.0 - labels, labels).astype(np.float32)

    def flips(self, n: int) -> np.ndarray:
        """
        Whether each of its next ``n`` labels is flipped, drawn from its generator as ``label`` draws them (one draw a
        label): the flips of ``n`` labels taken at once are those of ``n`` labels given one by one.

        :param n: the number of labels
        :return: a boolean array of shape (n,), True where the label is flipped
        """
        return self.rng.random(n) >= self.correctness

    def __repr__(self) -> str:
        return f"NoisyTeacher({self.teacher!r}, correctness={self.correctness}, seed={self.seed})"


#: ``AdviceTeacher``'s weight of the label "not optimal" of each action it did not name: at P = 0.75 with 2,500
#: advice, 0 gives DPS 1.09x the Boltzmann DQN's AUC, 0.25 8.0x, 0.5 8.7x, 1 3.3x (docs: "Labels that generalise")
ADVICE_OTHERS_WEIGHT = 0.5


class AdviceTeacher:
    """
    Advice from a simulated teacher: at a step it is asked about, it names an action the oracle calls optimal (as
    the teaching page's digit keys do), uniformly among them, and with probability ``1 - correctness`` a wrong one
    instead (uniformly among those the oracle does not call optimal; when every action is optimal, advice is right
    whatever). ``TeacherFeedbackCallback`` stores each advice as the label "optimal" of the named action in that
    step's observation, and the label "not optimal" of each other action at the weight ``others_weight`` (several
    actions may be optimal: the oracle's 2.5% rule; without those labels advice teaches the ensemble only that every
    action it hears about is optimal).

    :param oracle: a teacher with ``optimal_actions(observations) -> bool mask (batch, n_actions)``, e.g. a
        ``QValueOracle``
    :param correctness: P, the probability that an advice is right, in [0, 1]
    :param rate: the probability that it advises on a step it is asked about, in (0, 1]
    :param labels: whether it also labels the action taken (the oracle's label, flipped with probability
        ``1 - correctness``); ``False`` (default): advice only, every label NaN
    :param others_weight: how the actions it did not name enter the loss: each is labelled "not optimal" with this
        weight in (0, 1] (a guess, wrong for the other optimal actions: several may be optimal); 0 gives them no
        label. Default ``ADVICE_OTHERS_WEIGHT`` (0.5), measured best (docs: "Labels that generalise")
    :param seed: seed of its draws
    :param name: the trainer name of its advice (default: none, the callback's class name)
    """

    def __init__(
        self,
        oracle: Any,
        correctness: float = 1.0,
        rate: float = 1.0,
        labels: bool = False,
        others_weight: float = ADVICE_OTHERS_WEIGHT,
        seed: int | None = None,
        name: str | None = None,
    ) -> None:
        if not callable(getattr(oracle, "optimal_actions", None)):
            raise TypeError(
                "oracle: advice needs a teacher with optimal_actions(observations) (a QValueOracle), got "
                f"{type(oracle).__name__}"
            )
        self.oracle = oracle
        self.correctness = check_consistency(correctness, "correctness")
        self.rate = check_rate(rate, "rate")
        self.labels = check_bool(labels, "labels")
        self.advice_others_weight = 0.0 if others_weight == 0 else check_rate(others_weight, "others_weight")
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.name = name
        self.observation_space = getattr(oracle, "observation_space", None)
        self._noisy = NoisyTeacher(oracle, correctness, seed=None if seed is None else seed + 1)

    #: (see ``teachers.base.gives_advice``)
    gives_advice = True

    def advise(self, observations: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """
        The action it names in each observation, ``-1`` where it gives no advice.

        :param observations: a batch of observations
        :return: integers in [-1, n_actions), shape (batch,)
        """
        optimal = np.asarray(self.oracle.optimal_actions(observations), dtype=bool)
        n, n_actions = optimal.shape
        gives = self.rng.random(n) < self.rate
        right = np.asarray((self.rng.random(n) < self.correctness) | ~(~optimal).any(axis=1), dtype=bool)
        pool = np.where(right[:, None], optimal, ~optimal)
        # A uniform choice among each row's pool: the first action whose cumulative share passes a uniform draw
        shares = np.cumsum(pool, axis=1) / pool.sum(axis=1, keepdims=True)
        named = np.minimum((shares <= self.rng.random((n, 1))).sum(axis=1), n_actions - 1)
        return np.where(gives, named, -1).astype(np.int64)

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        if self.labels:
            return self._noisy.label(observations, actions)
        return np.full(len(np.asarray(actions).reshape(-1)), np.nan, dtype=np.float32)

    def __repr__(self) -> str:
        return (
            f"AdviceTeacher({self.oracle!r}, correctness={self.correctness}, rate={self.rate}, labels={self.labels}, "
            f"others_weight={self.advice_others_weight}, seed={self.seed})"
        )


def bundled_oracle_path(env_id: str) -> pathlib.Path | None:
    """The oracle bundled for ``env_id`` (``<env id>_oracle.zip`` in the package; the sparse Reacher's is
    ``reacher_oracle.zip``), or ``None`` when none is."""
    from sb3_policy_shaping.envs import SPARSE_REACHER_ID

    path = REACHER_ORACLE_PATH if env_id == SPARSE_REACHER_ID else ORACLE_DIR / f"{env_id}_oracle.zip"
    return path if path.is_file() else None


def bundled_oracles() -> dict[str, pathlib.Path]:
    """Every bundled oracle: env id -> its ``.zip`` (its card, the ``.json`` beside it, says how it was made)."""
    found = {}
    for card_path in sorted(ORACLE_DIR.glob("*.json")):
        card = json.loads(card_path.read_text())
        model_path = card_path.with_suffix(".zip")
        if model_path.is_file() and "env" in card:
            found[str(card["env"])] = model_path
    return found


def load_bundled_oracle(
    env_id: str, tolerance: float = paper.ORACLE_TOLERANCE, device: th.device | str = "cpu"
) -> QValueOracle:
    """
    The oracle bundled for ``env_id`` (see ``bundled_oracles``), as a ``QValueOracle``.

    :param env_id: the task
    :param tolerance: the oracle's relative Q-value tolerance (0: its greedy actions only)
    :param device: where its network runs
    """
    from stable_baselines3 import DQN

    path = bundled_oracle_path(env_id)
    if path is None:
        known = ", ".join(bundled_oracles()) or "none"
        raise ValueError(
            f"oracle: no oracle is bundled for {env_id!r} (bundled: {known}): give one (a saved DQN or QR-DQN of that "
            "env, e.g. from `sb3-policy-shaping train-oracle --env ...`)"
        )
    return QValueOracle(DQN.load(path, device=device), tolerance=tolerance)


def reacher_oracle_card() -> dict[str, Any]:
    """What the bundled oracle is: how it was trained (seed, steps, reward) and the figures it reaches."""
    return json.loads(REACHER_ORACLE_CARD.read_text())


def load_reacher_oracle(
    tolerance: float = paper.ORACLE_TOLERANCE, device: th.device | str = "cpu", path: str | pathlib.Path | None = None
) -> QValueOracle:
    """
    The oracle that ships with the package: a DQN trained on ``DiscreteSparseReacher-v0``
    (see ``python -m sb3_policy_shaping.teachers.train_oracle``), as a ``QValueOracle``; or another DQN saved by
    SB3 (``path``), e.g. one that ``train_oracle --distance-weight 0`` trained on the sparse reward alone.

    :param tolerance: the oracle's relative Q-value tolerance
    :param device: where the DQN runs
    :param path: a saved SB3 ``DQN`` (its ``.zip`` file) to use instead of the bundled one
    """
    from stable_baselines3 import DQN

    if path is not None:
        if not pathlib.Path(path).is_file():
            raise ValueError(f"path: no saved DQN at {str(path)!r} (the oracle's .zip file)")
        return QValueOracle(DQN.load(path, device=device), tolerance=tolerance)
    if not REACHER_ORACLE_PATH.exists():
        raise FileNotFoundError(
            f"the bundled oracle {REACHER_ORACLE_PATH} is missing; train it with "
            "`python -m sb3_policy_shaping.teachers.train_oracle`"
        )
    return QValueOracle(DQN.load(REACHER_ORACLE_PATH, device=device), tolerance=tolerance)
