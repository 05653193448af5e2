from sb3_policy_shaping.experiments.runs import RunResult, RunSpec, algorithm_registry, parse_hyperparameters, train_run

__all__ = ["RunResult", "RunSpec", "algorithm_registry", "parse_hyperparameters", "train_run"]
