"""
rl-zoo3 support: the package's algorithms under zoo names, Optuna samplers with the paper's ranges, and YAML-
friendly teacher callbacks. ``python -m sb3_policy_shaping.zoo train|enjoy ...`` registers them and runs rl-zoo3's
own ``train`` / ``enjoy`` with all their options; rl-zoo3's files are not touched.
"""

from typing import Any

from sb3_policy_shaping.zoo.callbacks import OracleFeedbackCallback, make_oracle

#: The zoo names of the package's algorithms
ZOO_NAMES = ("ps_dqn", "ps_qrdqn", "tamer_dqn", "boltzmann_dqn")


def zoo_algorithms() -> dict[str, Any]:
    """rl-zoo's algorithms with the package's added (``ps_dqn``, ``ps_qrdqn``, ``tamer_dqn``, ``boltzmann_dqn``)."""
    from rl_zoo3.utils import ALGOS

    register_algorithms()
    return ALGOS


def _feedback_params(trial: Any) -> dict[str, Any]:
    """The paper's search space (section 3.4), log-uniform."""
    return {
        "feedback_learning_rate": trial.suggest_float("feedback_learning_rate", 5e-5, 0.05, log=True),
        "feedback_l2": trial.suggest_float("feedback_l2", 1e-5, 0.01, log=True),
        "attenuation": trial.suggest_float("attenuation", 0.99997, 0.999997, log=True),
    }


def sample_feedback_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler of the feedback algorithms (DPS, DQN-TAMER): the paper's ranges."""
    return _feedback_params(trial)


def sample_boltzmann_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler of the Boltzmann DQN: its temperature schedule (the paper fixes it; here it is searched)."""
    return {
        "temperature_initial": trial.suggest_float("temperature_initial", 1.0, 100.0, log=True),
        "temperature_decay": trial.suggest_float("temperature_decay", 5_000.0, 100_000.0, log=True),
    }


def _identity(params: dict[str, Any]) -> dict[str, Any]:
    return dict(params)


def register_algorithms() -> None:
    """Add the package's algorithms and their Optuna samplers to rl-zoo3's tables (idempotent)."""
    from rl_zoo3 import hyperparams_opt, utils

    from sb3_policy_shaping import BoltzmannDQN, PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN

    utils.ALGOS.update(
        {"ps_dqn": PolicyShapingDQN, "ps_qrdqn": PolicyShapingQRDQN, "tamer_dqn": TamerDQN, "boltzmann_dqn": BoltzmannDQN}
    )
    for name in ("ps_dqn", "ps_qrdqn", "tamer_dqn"):
        hyperparams_opt.HYPERPARAMS_SAMPLER[name] = sample_feedback_params
        hyperparams_opt.HYPERPARAMS_CONVERTER[name] = _identity
    hyperparams_opt.HYPERPARAMS_SAMPLER["boltzmann_dqn"] = sample_boltzmann_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["boltzmann_dqn"] = _identity


__all__ = ["ZOO_NAMES", "OracleFeedbackCallback", "make_oracle", "register_algorithms", "zoo_algorithms"]
