"""The package's algorithms under rl-zoo3 names, and their Optuna samplers."""

from typing import Any

from sb3_policy_shaping.paper import SEARCH_RANGES

#: The zoo names of the package's algorithms
ZOO_NAMES = ("ps_dqn", "ps_qrdqn", "tamer_dqn", "boltzmann_dqn", "boltzmann_qrdqn")


def zoo_algorithms() -> dict[str, Any]:
    """rl-zoo's algorithms with the package's added (see ``ZOO_NAMES``)."""
    from rl_zoo3.utils import ALGOS

    register_algorithms()
    return ALGOS


def sample_feedback_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler of the feedback algorithms (DPS, DQN-TAMER): the paper's search space (section 3.4), log-uniform."""
    return {name: trial.suggest_float(name, low, high, log=True) for name, (low, high) in SEARCH_RANGES.items()}


def sample_boltzmann_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler of the Boltzmann DQN: its temperature schedule (the paper fixes it; here it is searched)."""
    return {
        "temperature_initial": trial.suggest_float("temperature_initial", 1.0, 100.0, log=True),
        "temperature_decay": trial.suggest_float("temperature_decay", 5_000.0, 100_000.0, log=True),
    }


def _identity(sampled_params: dict[str, Any]) -> dict[str, Any]:
    return dict(sampled_params)


def register_algorithms() -> None:
    """Add the package's algorithms and their Optuna samplers to rl-zoo3's tables (idempotent)."""
    from rl_zoo3 import hyperparams_opt, utils

    from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
    from sb3_policy_shaping.boltzmann_qrdqn import BoltzmannQRDQN
    from sb3_policy_shaping.ps_dqn import PolicyShapingDQN
    from sb3_policy_shaping.ps_qrdqn import PolicyShapingQRDQN
    from sb3_policy_shaping.tamer_dqn import TamerDQN

    utils.ALGOS.update(
        {
            "ps_dqn": PolicyShapingDQN,
            "ps_qrdqn": PolicyShapingQRDQN,
            "tamer_dqn": TamerDQN,
            "boltzmann_dqn": BoltzmannDQN,
            "boltzmann_qrdqn": BoltzmannQRDQN,
        }
    )
    for name in ("ps_dqn", "ps_qrdqn", "tamer_dqn"):
        hyperparams_opt.HYPERPARAMS_SAMPLER[name] = sample_feedback_params
        hyperparams_opt.HYPERPARAMS_CONVERTER[name] = _identity
    for name in ("boltzmann_dqn", "boltzmann_qrdqn"):
        hyperparams_opt.HYPERPARAMS_SAMPLER[name] = sample_boltzmann_params
        hyperparams_opt.HYPERPARAMS_CONVERTER[name] = _identity
