from sb3_policy_shaping.experiments.runs import RunResult, RunSpec, algorithm_registry, train_run

__all__ = ["RunResult", "RunSpec", "algorithm_registry", "train_run"]
