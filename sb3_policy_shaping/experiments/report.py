"""Tables and figures from a sweep's records: Table 1, the best settings of section 4.1 and Figure 3."""

import csv
import io
import pathlib
from collections import defaultdict
from typing import Any

import numpy as np

from sb3_policy_shaping import paper
from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.experiments.protocol import Protocol
from sb3_policy_shaping.experiments.runs import RunSpec, algorithm_registry
from sb3_policy_shaping.experiments.statistics import anova_and_tukey, format_p
from sb3_policy_shaping.experiments.store import ResultStore

#: The hyper-parameters of the random search, shown in the best-settings table
SEARCHED = tuple(paper.SEARCH_RANGES)
# Table 1's p-value columns say which test gave them: "p (Tukey HSD) DPS vs DQN", ..., "p (one-way ANOVA)"
TUKEY = "p (Tukey HSD)"
ANOVA = "p (one-way ANOVA)"


class Groups:
    """The successful runs of a sweep, grouped by experiment, algorithm, P and setting."""

    def __init__(self, records: list[dict[str, Any]], baseline: str = "dqn") -> None:
        self.baseline = baseline
        self.runs: dict[tuple[str, str, float, int], list[dict[str, Any]]] = defaultdict(list)
        for record in records:
            if record.get("status") != "ok":
                continue
            spec = RunSpec.from_dict(record["spec"])
            p = 1.0 if spec.algorithm == baseline else spec.correctness
            self.runs[(spec.experiment, spec.algorithm, p, spec.setting)].append(record)

    def baseline_runs(self, experiment: str) -> list[dict[str, Any]]:
        return [r for (e, a, _, _), runs in self.runs.items() if e == experiment and a == self.baseline for r in runs]

    def settings(self, experiment: str, algorithm: str, p: float) -> dict[int, list[dict[str, Any]]]:
        return {s: runs for (e, a, q, s), runs in self.runs.items() if (e, a, q) == (experiment, algorithm, p)}

    def group(self, experiment: str, algorithm: str, p: float) -> tuple[list[dict[str, Any]], int | None]:
        """The runs that stand for ``algorithm`` at ``p``: the best setting's ("best") or all of them ("average")."""
        if algorithm == self.baseline:
            return self.baseline_runs(experiment), None
        settings = self.settings(experiment, algorithm, p)
        if not settings:
            return [], None
        if experiment == "best":
            best = max(settings, key=lambda s: np.mean([r["auc"] for r in settings[s]]))
            return settings[best], best
        return [r for runs in settings.values() for r in runs], None


def _aucs(runs: list[dict[str, Any]]) -> np.ndarray:
    return np.array([r["auc"] for r in runs], dtype=np.float64)


def table_1(groups: Groups, experiment: str, algorithms: list[str], correctness: list[float]) -> list[dict[str, Any]]:
    """One row per P: mean AUC of each algorithm, Tukey HSD p-value of each pair (column ``"p (Tukey HSD) A vs B"``),
    one-way ANOVA p-value (column ``"p (one-way ANOVA)"``)."""
    names = {key: value[0] for key, value in algorithm_registry().items()}
    order = [*algorithms, groups.baseline]
    rows = []
    for p in correctness:
        aucs = {a: _aucs(groups.group(experiment, a, p)[0]) for a in order}
        row: dict[str, Any] = {"P": p}
        for a in order:
            row[names.get(a, a)] = float(aucs[a].mean()) if len(aucs[a]) else float("nan")
            row[f"n {names.get(a, a)}"] = len(aucs[a])
        testable = {a: v for a, v in aucs.items() if len(v) >= 2}
        statistics: dict[str, Any] = (
            anova_and_tukey(testable) if len(testable) >= 2 else {"anova_p": float("nan"), "tukey": {}}
        )
        for first, second in [(a, groups.baseline) for a in algorithms] + list(zip(algorithms, algorithms[1:])):
            pair = statistics["tukey"].get((first, second), statistics["tukey"].get((second, first), float("nan")))
            row[f"{TUKEY} {names.get(first, first)} vs {names.get(second, second)}"] = pair
        row[ANOVA] = statistics["anova_p"]
        rows.append(row)
    return rows


def summary_table(groups: Groups, experiment: str, algorithms: list[str], correctness: list[float]) -> list[dict[str, Any]]:
    """Side by side, per P: each algorithm's mean final cumulative reward, mean AUC, AUC ratio to the baseline and
    mean episode return (the measure of tasks whose reward comes at every step)."""
    names = {key: value[0] for key, value in algorithm_registry().items()}
    baseline_aucs = _aucs(groups.baseline_runs(experiment))
    baseline_auc = float(baseline_aucs.mean()) if len(baseline_aucs) else float("nan")
    rows = []
    for p in correctness:
        for algorithm in [*algorithms, groups.baseline]:
            runs = groups.group(experiment, algorithm, p)[0]
            if not runs:
                continue
            aucs = _aucs(runs)
            rows.append(
                {
                    "P": p,
                    "algorithm": names.get(algorithm, algorithm),
                    "runs": len(runs),
                    "cumulative reward": float(np.mean([r["final_reward"] for r in runs])),
                    "mean AUC": float(aucs.mean()),
                    "AUC / DQN": float(aucs.mean()) / baseline_auc if baseline_auc else float("nan"),
                    # (the measure of tasks that reward every step, where the AUC hardly differs; NaN in older records)
                    "mean episode return": float(np.mean([r.get("mean_episode_return", np.nan) for r in runs])),
                }
            )
    return rows


def best_settings(groups: Groups, algorithms: list[str], correctness: list[float]) -> list[dict[str, Any]]:
    """Section 4.1: the best setting of each algorithm and P (by mean AUC), its hyper-parameters and AUC."""
    names = {key: value[0] for key, value in algorithm_registry().items()}
    rows = []
    for p in correctness:
        for algorithm in algorithms:
            runs, setting = groups.group("best", algorithm, p)
            if setting is None:
                continue
            hyperparameters = runs[0]["spec"]["hyperparameters"]
            aucs = _aucs(runs)
            rows.append(
                {
                    "P": p,
                    "algorithm": names.get(algorithm, algorithm),
                    "setting": setting,
                    **{name: hyperparameters.get(name, float("nan")) for name in SEARCHED},
                    "mean AUC": float(aucs.mean()),
                    "sd AUC": float(aucs.std(ddof=1)) if len(aucs) > 1 else float("nan"),
                    "runs": len(aucs),
                }
            )
    return rows


def _cell(value: Any, column: str) -> str:
    if column == "P":
        return f"{value:g}"
    if isinstance(value, float):
        if column.startswith(TUKEY) or column == ANOVA:
            return format_p(value)
        if column in SEARCHED:
            return f"{value:.6g}"
        if column == "AUC / DQN":
            return f"{value:.2f}"
        return f"{value:.1f}" if not np.isnan(value) else "n/a"
    return str(value)


def to_markdown(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "(no completed runs)\n"
    columns = list(rows[0])
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_cell(row[c], c) for c in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def to_csv(rows: list[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return buffer.getvalue()


def figure_3(groups: Groups, experiment: str, algorithms: list[str], correctness: list[float], path: pathlib.Path) -> None:
    """For each P, the mean cumulative reward curve of each algorithm with the min-max range over runs shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = {key: value[0] for key, value in algorithm_registry().items()}
    figure, axes = plt.subplots(1, len(correctness), figsize=(5.2 * len(correctness), 4.2), squeeze=False, sharey=True)
    for axis, p, letter in zip(axes[0], correctness, "abcdefgh"):
        for algorithm in [*algorithms, groups.baseline]:
            runs = groups.group(experiment, algorithm, p)[0]
            if not runs:
                continue
            steps = np.asarray(runs[0]["curve"]["steps"])
            curves = np.stack([np.interp(steps, r["curve"]["steps"], r["curve"]["cumulative_reward"]) for r in runs])
            axis.plot(steps, curves.mean(axis=0), label=f"{names.get(algorithm, algorithm)} ({len(runs)} runs)")
            axis.fill_between(steps, curves.min(axis=0), curves.max(axis=0), alpha=0.2)
        axis.set_title(f"({letter}) {p:.0%} correct feedback")
        axis.set_xlabel("time step")
        axis.grid(alpha=0.3)
        axis.legend(loc="upper left", fontsize=8)
    axes[0][0].set_ylabel("mean cumulative reward")
    title = "best-performing hyper-parameters" if experiment == "best" else "all hyper-parameter settings"
    figure.suptitle(f"Figure 3: {title} (shaded: min-max over runs)")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    atomic_write(path, lambda file: file.write(buffer.getvalue()))


def missing_runs(store: ResultStore, protocol: Protocol) -> dict[str, list[str]]:
    """The runs of the protocol that have no record yet, and those that crashed (with their errors)."""
    missing, failed = [], []
    for spec in protocol.all_runs():
        record = store.read(spec)
        if record is None:
            missing.append(spec.run_id)
        elif record.get("status") != "ok":
            failed.append(f"{spec.run_id}: {record.get('error')}")
    return {"missing": missing, "failed": failed}


def write_report(store: ResultStore, protocol: Protocol, output: pathlib.Path | None = None) -> dict[str, Any]:
    """Write every table (Markdown and CSV) and figure into ``output`` (default ``<sweep>/report``)."""
    output = output or store.root / "report"
    output.mkdir(parents=True, exist_ok=True)
    groups = Groups(store.records(), protocol.baseline)
    algorithms, correctness = list(protocol.algorithms), list(protocol.correctness)
    written: dict[str, Any] = {"tables": {}, "files": []}

    def save(name: str, text: str) -> None:
        atomic_write(output / name, lambda file: file.write(text.encode()))
        written["files"].append(str(output / name))

    for experiment in protocol.experiments:
        rows = summary_table(groups, experiment, algorithms, correctness)
        written["tables"][f"summary_{experiment}"] = rows
        save(f"summary_{experiment}.md", to_markdown(rows))
        rows = table_1(groups, experiment, algorithms, correctness)
        written["tables"][experiment] = rows
        save(f"table1_{experiment}.md", to_markdown(rows))
        save(f"table1_{experiment}.csv", to_csv(rows))
        figure_3(groups, experiment, algorithms, correctness, output / f"figure3_{experiment}.png")
        written["files"].append(str(output / f"figure3_{experiment}.png"))
    if "best" in protocol.experiments:
        rows = best_settings(groups, algorithms, correctness)
        written["tables"]["best_settings"] = rows
        save("best_settings.md", to_markdown(rows))
        save("best_settings.csv", to_csv(rows))
    written["missing"] = missing_runs(store, protocol)
    return written
