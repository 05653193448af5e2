"""Teacher feedback configured in rl-zoo YAML files: every argument is a plain value."""

import pathlib
from typing import Any

from sb3_policy_shaping import paper
from sb3_policy_shaping.common.callbacks import TeacherFeedbackCallback
from sb3_policy_shaping.teachers import NoisyTeacher, QValueOracle, load_reacher_oracle
from sb3_policy_shaping.zoo.algorithms import zoo_algorithms

#: Oracles known by name
NAMED_ORACLES = ("reacher_oracle",)


def make_oracle(oracle: str, algo: str = "dqn", tolerance: float = paper.ORACLE_TOLERANCE) -> QValueOracle:
    """
    An oracle from its name (``reacher_oracle``: the bundled one) or the path of a saved SB3 model.

    :param oracle: a name in ``NAMED_ORACLES`` or a path to a ``.zip`` saved by SB3 or this package
    :param algo: the algorithm of a saved model: an rl-zoo name (dqn, qrdqn, ps_dqn, ...)
    :param tolerance: the oracle's relative Q-value tolerance
    """
    if oracle == "reacher_oracle":
        return load_reacher_oracle(tolerance=tolerance)
    path = pathlib.Path(oracle)
    if not (path.exists() or path.with_suffix(".zip").exists()):
        raise ValueError(
            f"oracle: {oracle!r} is neither a known oracle ({', '.join(NAMED_ORACLES)}) nor the path of a saved model"
        )
    algorithms = zoo_algorithms()
    if algo not in algorithms:
        raise ValueError(f"oracle_algo: {algo!r} is not one of {sorted(algorithms)}")
    return QValueOracle(algorithms[algo].load(path, device="cpu"), tolerance=tolerance)


class OracleFeedbackCallback(TeacherFeedbackCallback):
    """
    ``TeacherFeedbackCallback`` with a simulated teacher given by plain values, for rl-zoo YAML files::

        callback:
          - sb3_policy_shaping.zoo.OracleFeedbackCallback:
              oracle: reacher_oracle     # or the path of a saved model
              correctness: 0.75
              seed: 0

    :param oracle: ``reacher_oracle`` (the bundled one) or the path of a saved SB3 model with Q-values
    :param correctness: P, the probability that a label is kept (the rest are flipped), in [0, 1]
    :param seed: seed of the label noise
    :param feedback_stop: number of steps with feedback
    :param tolerance: the oracle's relative Q-value tolerance
    :param oracle_algo: the algorithm of a saved model (rl-zoo name)
    :param verbose: verbosity level
    """

    def __init__(
        self,
        oracle: str = "reacher_oracle",
        correctness: float = 1.0,
        seed: int | None = None,
        feedback_stop: int = paper.FEEDBACK_STOP,
        tolerance: float = paper.ORACLE_TOLERANCE,
        oracle_algo: str = "dqn",
        verbose: int = 0,
        **unknown: Any,
    ) -> None:
        if unknown:
            raise ValueError(f"OracleFeedbackCallback: unknown arguments {sorted(unknown)}")
        if not isinstance(oracle, str):
            raise ValueError(f"oracle must be a name or a path, got {oracle!r}")
        self.oracle_name = oracle
        teacher = NoisyTeacher(make_oracle(oracle, oracle_algo, tolerance), correctness=correctness, seed=seed)
        super().__init__(teacher, feedback_stop=feedback_stop, verbose=verbose)
