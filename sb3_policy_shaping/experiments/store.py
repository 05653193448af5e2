"""Sweep results on disk: one JSON record per run, written atomically as each run ends."""

import json
import pathlib
import platform
from typing import Any

import numpy as np

from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.experiments.runs import RunSpec

#: Points kept of each cumulative-reward curve (the AUC is computed on the full curve)
CURVE_POINTS = 500


def versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    from sb3_policy_shaping.version import __version__

    return {
        "python": platform.python_version(),
        "sb3_policy_shaping": __version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
    }


def subsample_curve(cumulative_rewards: np.ndarray, points: int = CURVE_POINTS) -> tuple[list[int], list[float]]:
    """(time steps, cumulative rewards) at ``points`` evenly spaced steps, the last step included."""
    n = len(cumulative_rewards)
    if n == 0:
        return [], []
    steps = np.unique(np.linspace(1, n, num=min(points, n)).round().astype(int))
    return steps.tolist(), cumulative_rewards[steps - 1].astype(float).tolist()


class ResultStore:
    """
    A folder of run records: ``<root>/runs/<run_id>.json``, each with the run's spec, seed, versions, wall time,
    AUC and (subsampled) curve, or its error. Writes are atomic: an interrupted sweep never leaves half a record.

    :param root: the sweep's folder
    """

    def __init__(self, root: str | pathlib.Path) -> None:
        self.root = pathlib.Path(root)
        self.runs_dir = self.root / "runs"

    def path(self, spec: RunSpec) -> pathlib.Path:
        return self.runs_dir / f"{spec.run_id}.json"

    def write(self, record: dict[str, Any]) -> None:
        spec = RunSpec.from_dict(record["spec"])
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        content = (json.dumps(record, indent=1) + "\n").encode()
        atomic_write(self.path(spec), lambda file: file.write(content))

    def read(self, spec: RunSpec) -> dict[str, Any] | None:
        path = self.path(spec)
        if not path.exists():
            return None
        return json.loads(path.read_text())

    def records(self) -> list[dict[str, Any]]:
        if not self.runs_dir.exists():
            return []
        return [json.loads(path.read_text()) for path in sorted(self.runs_dir.glob("*.json"))]

    def is_done(self, spec: RunSpec) -> bool:
        """Whether the run has a successful record (runs that crashed are run again)."""
        record = self.read(spec)
        return record is not None and record.get("status") == "ok"

    def write_protocol(self, protocol: dict[str, Any]) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        content = (json.dumps(protocol, indent=2) + "\n").encode()
        atomic_write(self.root / "protocol.json", lambda file: file.write(content))

    def read_protocol(self) -> dict[str, Any] | None:
        path = self.root / "protocol.json"
        return json.loads(path.read_text()) if path.exists() else None
