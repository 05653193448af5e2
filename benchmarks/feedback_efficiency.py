"""
Feedback efficiency: how well DPS learns from the feedback a person can give (issue "Fewer, realistic labels").

    python benchmarks/feedback_efficiency.py [--steps 100000] [--seeds 5] [--budgets 250 1000 2500] [--parts 1 2 3 4]

On the paper's protocol (DiscreteSparseReacher-v0, ``--steps`` steps, feedback period 10,000 steps, default
hyper-parameters), each comparison's AUC (area under the cumulative-reward curve) as a ratio to the Boltzmann DQN's
(no feedback), measured in the same benchmark:

1. Labels needed, at P = 0.75 (C = P): ``feedback_query="random"`` and ``"uncertainty"`` with each budget of
   ``--budgets``, and the paper's every-step protocol (10,000 labels). Printed: the AUC ratios, the fraction of the
   every-step AUC that each budget reaches, and a one-sided Welch test of "uncertainty beats random" per budget.
2. Unknown consistency: ``consistency="auto"`` against the true C at P = 0.75 and 0.6 (fraction of the true C's
   AUC, final estimate), and a ``TeacherPanel`` of three trainers at P = 0.9, 0.7 and 0.55 taking turns (each
   trainer's final estimate).
3. People-like feedback: a Boltzmann-rational teacher (rationality 1: about 75% right on the states it labels,
   wrong mostly where actions are close to the optimality threshold) that labels 30% of the steps (sparse), each
   label 2 +- 1 steps late, with the agent crediting labels 2 steps back (``credit_delay=2``) or not at all.
4. What limits the largest budget of ``--budgets`` (only with ``--parts 4``): random queries with and without the
   bootstrap views that uncertainty queries train on, the same number of labels on the first steps of the period,
   and queries by uncertainty with every head on every label, with fewer gradient steps and with a stronger L2.
   (``benchmarks/label_curve.py`` looks at the feedback network alone, offline.)

The runs are those of the experiments command, shared with ``benchmarks/learning.py`` (same ``--output``: its
Boltzmann DQN and every-step DPS runs are reused, and the other way round). ``--results`` gets one JSON line per
run, ``--plot`` the figure of part 1.
"""

import argparse
import json
import os
import pathlib

import numpy as np
from learning import run_tag, summary_line
from scipy import stats

from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.experiments import RunSpec
from sb3_policy_shaping.experiments.store import ResultStore
from sb3_policy_shaping.experiments.sweep import run_sweep
from sb3_policy_shaping.teachers.oracles import ADVICE_OTHERS_WEIGHT

PEOPLE_LIKE = {"rationality": 1.0, "sparse_rate": 0.3, "delay_steps": 2, "jitter_steps": 1}
PANEL = [0.9, 0.7, 0.55]


class Benchmark:
    def __init__(self, steps: int, seeds: int, store: ResultStore, workers: int) -> None:
        self.steps, self.seeds, self.store, self.workers = steps, seeds, store, workers

    def specs(self, algorithm: str, p: float = 1.0, hp: dict | None = None, teacher: dict | None = None) -> list[RunSpec]:
        hp = dict(hp or {})
        teacher = dict(teacher or {})
        tagged = {**hp, "teacher": teacher} if teacher else hp  # (as benchmarks/learning.py names the same runs)
        return [
            RunSpec(
                algorithm,
                seed,
                self.steps,
                p,
                hyperparameters=tuple(sorted(hp.items())),
                experiment=run_tag(algorithm, tagged),
                teacher=tuple(sorted(teacher.items())),
            )
            for seed in range(self.seeds)
        ]

    def run(self, groups: list[list[RunSpec]]) -> None:
        specs = [spec for group in groups for spec in group]
        counts = run_sweep(specs, self.store, workers=self.workers)
        print(f"{counts['total']} runs: {counts['skipped']} already done, {counts['ok']} done, {counts['error']} crashed")
        if counts["error"]:
            raise SystemExit(f"runs crashed (their errors are in {self.store.root}/runs); run again to retry")

    def records(self, group: list[RunSpec]) -> list[dict]:
        return [record for record in (self.store.read(spec) for spec in group) if record and record["status"] == "ok"]

    def aucs(self, group: list[RunSpec]) -> np.ndarray:
        return np.array([record["auc"] for record in self.records(group)])


def welch(a: np.ndarray, b: np.ndarray) -> float:
    return float(stats.ttest_ind(a, b, equal_var=False, alternative="greater").pvalue)


def labels_needed(bench: Benchmark, budgets: list[int], plot: pathlib.Path | None) -> list[list[RunSpec]]:
    p = 0.75
    baseline = bench.specs("dqn")
    every_step = bench.specs("dps", p)
    by_query = {
        (query, budget): bench.specs("dps", p, {"feedback_query": query, "feedback_budget": budget})
        for query in ("random", "uncertainty")
        for budget in budgets
    }
    groups = [baseline, every_step, *by_query.values()]
    bench.run(groups)
    reference = bench.aucs(baseline).mean()
    full = bench.aucs(every_step)
    print(f"\n1. Labels needed (P = C = 0.75, {bench.steps} steps, {bench.seeds} seeds; AUC / Boltzmann DQN's)")
    print("| queries | labels | AUC ratio (sd) | of every-step AUC | uncertainty > random: one-sided Welch p |")
    print("|---|---:|---:|---:|---:|")
    print(f"| every step (the paper) | 10000 | {full.mean() / reference:.2f} ({full.std(ddof=1) / reference:.2f}) | 100% | |")
    curves: dict[str, list[tuple[int, float, float]]] = {"random": [], "uncertainty": []}
    for budget in budgets:
        for query in ("random", "uncertainty"):
            values = bench.aucs(by_query[(query, budget)])
            p_value = welch(values, bench.aucs(by_query[("random", budget)])) if query == "uncertainty" else None
            print(
                f"| {query} | {budget} | {values.mean() / reference:.2f} ({values.std(ddof=1) / reference:.2f}) | "
                f"{values.mean() / full.mean():.0%} | {'' if p_value is None else f'{p_value:.2g}'} |"
            )
            curves[query].append((budget, values.mean() / reference, values.std(ddof=1) / reference / np.sqrt(len(values))))
    if plot is not None:
        plot_labels_needed(curves, full / reference, bench.steps, bench.seeds, plot)
    return groups


def plot_labels_needed(
    curves: dict[str, list[tuple[int, float, float]]], every_step: np.ndarray, steps: int, seeds: int, plot: pathlib.Path
) -> None:
    """The figure of part 1: AUC / the Boltzmann DQN's against the labels asked for (``every_step``: the ratios of
    the every-step runs; ``curves``: (budget, mean ratio, its standard error) per query strategy)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 4))
    for query, points in curves.items():
        x, y, error = zip(*points)
        axes.errorbar(x, y, yerr=error, marker="o", capsize=3, label=f'feedback_query="{query}"')
    error = every_step.std(ddof=1) / np.sqrt(len(every_step))
    axes.errorbar([10_000], [every_step.mean()], yerr=[error], marker="s", color="black", label="every step (paper)")
    axes.axhline(1.0, color="grey", linestyle=":", label="Boltzmann DQN (no feedback)")
    axes.set_xscale("log")
    axes.set_xlabel("labels asked for in the feedback period (10,000 steps)")
    axes.set_ylabel("AUC / Boltzmann DQN's AUC")
    axes.set_title(f"DPS at P = 0.75, {steps:,} steps, {seeds} seeds (mean +- s.e.)")
    axes.legend()
    figure.tight_layout()
    plot.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(plot, dpi=120)
    print(f"plot: {plot}")


def plot_from_results(results: pathlib.Path, plot: pathlib.Path) -> None:
    """The figure of part 1 drawn again from a ``--results`` file, without running anything (``make figures``)."""
    records = [json.loads(line) for line in results.read_text().splitlines() if line.strip()]
    ok = [record for record in records if record.get("status") == "ok"]
    reference = np.mean([record["auc"] for record in ok if record["algorithm"] == "dqn"])
    at_p = [record for record in ok if record["algorithm"] == "dps" and record["correctness"] == 0.75]
    # every step labelled by the noisy oracle itself (part 3's people-like teachers label fewer, with the same settings)
    every_step = [r["auc"] for r in at_p if not r["hyperparameters"] and (r.get("feedback") or {}).get("labels") == 10_000]
    every_step = np.array(every_step) / reference
    curves: dict[str, list[tuple[int, float, float]]] = {"random": [], "uncertainty": []}
    for query, points in curves.items():
        chosen = [record for record in at_p if record["hyperparameters"].get("feedback_query") == query]
        for budget in sorted({record["hyperparameters"]["feedback_budget"] for record in chosen}):
            ratios = np.array([r["auc"] for r in chosen if r["hyperparameters"]["feedback_budget"] == budget]) / reference
            points.append((budget, ratios.mean(), ratios.std(ddof=1) / np.sqrt(len(ratios))))
    if not every_step.size or not all(curves.values()):
        raise SystemExit(f"--plot-from: {results} holds no runs of part 1 (P = 0.75, every step and queries)")
    plot_labels_needed(curves, every_step, ok[0]["steps"], len(every_step), plot)


def unknown_consistency(bench: Benchmark) -> list[list[RunSpec]]:
    baseline = bench.specs("dqn")
    pairs = {p: (bench.specs("dps", p), bench.specs("dps", p, {"consistency": "auto"})) for p in (0.75, 0.6)}
    panel = bench.specs("dps", round(float(np.mean(PANEL)), 4), {"consistency": "auto"}, {"panel": PANEL})
    groups = [baseline, *(group for pair in pairs.values() for group in pair), panel]
    bench.run(groups)
    reference = bench.aucs(baseline).mean()
    print(f"\n2. Unknown consistency ({bench.steps} steps, {bench.seeds} seeds)")
    print(
        "| teacher | C | AUC ratio (sd) | of the true C's AUC | auto < true C: one-sided Welch p | "
        "final estimate of C (sd) | runs within 0.05 of P |"
    )
    print("|---|---|---:|---:|---:|---:|---:|")
    for p, (true_c, auto) in pairs.items():
        true_values, auto_values = bench.aucs(true_c), bench.aucs(auto)
        estimates = np.array([next(iter(r["feedback"]["consistency"].values())) for r in bench.records(auto)])
        true_sd = true_values.std(ddof=1) / reference
        print(f"| P = {p} | C = P | {true_values.mean() / reference:.2f} ({true_sd:.2f}) | 100% | | | |")
        print(
            f"| P = {p} | auto | {auto_values.mean() / reference:.2f} ({auto_values.std(ddof=1) / reference:.2f}) | "
            f"{auto_values.mean() / true_values.mean():.0%} | {welch(true_values, auto_values):.2g} | "
            f"{estimates.mean():.3f} ({estimates.std(ddof=1):.3f}) | "
            f"{np.sum(np.abs(estimates - p) <= 0.05)} of {len(estimates)} |"
        )
    records = bench.records(panel)
    estimates = np.array([[r["feedback"]["consistency"][f"trainer{i}"] for i in range(len(PANEL))] for r in records])
    ordered = np.mean([bool(np.all(np.diff(row) < 0)) for row in estimates])
    within = np.sum(np.abs(estimates - np.array(PANEL)) <= 0.07, axis=0)
    described = ", ".join(
        f"P = {p}: {m:.3f} ({s:.3f}), within 0.07 in {w} of {len(estimates)} runs"
        for p, m, s, w in zip(PANEL, estimates.mean(0), estimates.std(0, ddof=1), within)
    )
    print(
        f"| panel {PANEL}, round robin | auto | {bench.aucs(panel).mean() / reference:.2f} | | | {described}; "
        f"ordered rightly in {ordered:.0%} of the runs | |"
    )
    return groups


def people_like(bench: Benchmark) -> list[list[RunSpec]]:
    baseline = bench.specs("dqn")
    p = 0.75  # C given to the agent: the teacher's mean correctness
    with_credit = bench.specs("dps", p, {}, {**PEOPLE_LIKE, "credit_delay": 2})
    without_credit = bench.specs("dps", p, {}, {**PEOPLE_LIKE, "credit_delay": 0})
    groups = [baseline, with_credit, without_credit]
    bench.run(groups)
    reference = bench.aucs(baseline)
    print(f"\n3. People-like feedback: {PEOPLE_LIKE}, C = 0.75 ({bench.steps} steps, {bench.seeds} seeds)")
    print("| credit assignment | labels | teacher's measured correctness | AUC ratio (sd) | > Boltzmann DQN: p |")
    print("|---|---:|---:|---:|---:|")
    for name, group in (("credit_delay = 2 (the true mean delay)", with_credit), ("none (credit_delay = 0)", without_credit)):
        records = bench.records(group)
        values = np.array([r["auc"] for r in records])
        labels = np.mean([r["feedback"]["labels"] for r in records])
        correctness = np.mean([r["feedback"]["teacher_correctness"] for r in records])
        print(
            f"| {name} | {labels:.0f} | {correctness:.3f} | {values.mean() / reference.mean():.2f} "
            f"({values.std(ddof=1) / reference.mean():.2f}) | {welch(values, reference):.2g} |"
        )
    return groups


def what_limits_a_budget(bench: Benchmark, budget: int) -> list[list[RunSpec]]:
    p = 0.75
    baseline, every_step = bench.specs("dqn"), bench.specs("dps", p)
    uncertainty = {"feedback_query": "uncertainty", "feedback_budget": budget}
    random = {"feedback_query": "random", "feedback_budget": budget}
    variants = {
        "uncertainty (the defaults: bootstrap views p = 0.5)": uncertainty,
        "random (the defaults: every head on every label)": random,
        "random, feedback_bootstrap=0.5 (the views of uncertainty)": {**random, "feedback_bootstrap": 0.5},
        f"every step until {budget} labels (the first {budget} steps)": {
            "feedback_query": "every_step",
            "feedback_budget": budget,
        },
        "uncertainty, feedback_bootstrap=1 (every head on every label)": {**uncertainty, "feedback_bootstrap": 1.0},
        "uncertainty, feedback_gradient_steps=1 (a quarter of the passes over the labels)": {
            **uncertainty,
            "feedback_gradient_steps": 1,
        },
        "uncertainty, feedback_l2=1e-3 (10x the L2)": {**uncertainty, "feedback_l2": 1e-3},
    }
    groups = {name: bench.specs("dps", p, hp) for name, hp in variants.items()}
    bench.run([baseline, every_step, *groups.values()])
    reference, full_values = bench.aucs(baseline).mean(), bench.aucs(every_step)
    full = full_values.mean()
    print(f"\n4. What limits {budget} labels (P = C = 0.75, {bench.steps} steps, {bench.seeds} seeds; AUC / Boltzmann DQN's)")
    defaults = bench.aucs(next(iter(groups.values())))
    print("| queries and settings | AUC ratio (sd) | of every-step AUC | against the first row: two-sided Welch p |")
    print("|---|---:|---:|---:|")
    print(
        f"| every step, 10000 labels (the paper) | {full / reference:.2f} "
        f"({full_values.std(ddof=1) / reference:.2f}) | 100% | |"
    )
    for index, (name, group) in enumerate(groups.items()):
        values = bench.aucs(group)
        p_value = "" if index == 0 else f"{stats.ttest_ind(values, defaults, equal_var=False).pvalue:.2g}"
        print(
            f"| {name} | {values.mean() / reference:.2f} ({values.std(ddof=1) / reference:.2f}) | "
            f"{values.mean() / full:.0%} | {p_value} |"
        )
    return [baseline, every_step, *groups.values()]


#: Part 5: each lever of learning from what is not labelled, alone (issue "Labels that generalise"), by short name
LEVERS = {
    "raw": ("raw observation (today)", {}),
    "dynamics": ('feedback_representation="dynamics"', {"feedback_representation": "dynamics"}),
    "q_features": ('feedback_representation="q_features"', {"feedback_representation": "q_features"}),
    "pseudo": ("feedback_pseudo_labels=0.99", {"feedback_pseudo_labels": 0.99}),
    "steps16": ("feedback_gradient_steps=16 (labels reused 4x more)", {"feedback_gradient_steps": 16}),
    "l2": ("feedback_l2=3e-4 (3x the L2)", {"feedback_l2": 3e-4}),
    "positive_others": (
        "feedback_positive_others_weight=0.5 (a label 1 also labels the other actions 0, at half weight)",
        {"feedback_positive_others_weight": 0.5},
    ),
}


def generalisation(
    bench: Benchmark,
    budgets: list[int],
    query: str,
    levers: dict[str, dict],
    p: float = 0.75,
    advice: str | None = None,
    others_weight: float = ADVICE_OTHERS_WEIGHT,
) -> list[list[RunSpec]]:
    """Part 5: each of ``levers`` (name: settings; the first is the reference) with each budget, beside every step
    (labels of the noisy oracle); with ``advice`` ("alone" or "with_labels"), the budgets are spent on an
    ``AdviceTeacher``'s advice instead, alone or beside its label of the action taken."""
    teacher = {"advice": True if advice == "alone" else advice, "advice_others_weight": others_weight} if advice else None
    baseline, every_step = bench.specs("dqn"), bench.specs("dps", p, {"feedback_query": "every_step"})
    groups = {
        (name, budget): bench.specs("dps", p, {"feedback_query": query, "feedback_budget": budget, **hp}, teacher)
        for budget in budgets
        for name, hp in levers.items()
    }
    bench.run([baseline, every_step, *groups.values()])
    reference, full_values = bench.aucs(baseline).mean(), bench.aucs(every_step)
    full = full_values.mean()
    asked = {None: "labels", "alone": "advice", "with_labels": "advice and labels"}[advice]
    if advice:
        asked += f", the actions not named labelled not optimal at weight {others_weight}"
    setup = f"{query} queries for {asked}, P = C = {p}, {bench.steps} steps, {bench.seeds} seeds"
    print(f"\n5. Learning from what is not labelled ({setup})")
    print(
        "| setting | labels | AUC ratio (sd) | of every-step AUC | > first row's, same budget: Welch p | time / first row's |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    full_sd = full_values.std(ddof=1) / reference
    print(f"| every step (the paper) | 10000 | {full / reference:.2f} ({full_sd:.2f}) | 100% | | |")
    first = next(iter(levers))
    for budget in budgets:
        today = bench.aucs(groups[(first, budget)])
        today_time = np.mean([record["wall_time"] for record in bench.records(groups[(first, budget)])])
        for name in levers:
            group = groups[(name, budget)]
            values = bench.aucs(group)
            wall = np.mean([record["wall_time"] for record in bench.records(group)])
            p_value = "" if name == first else f"{welch(values, today):.2g}"
            print(
                f"| {name} | {budget} | {values.mean() / reference:.2f} ({values.std(ddof=1) / reference:.2f}) | "
                f"{values.mean() / full:.0%} | {p_value} | {wall / today_time:.2f} |"
            )
    return [baseline, every_step, *groups.values()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100_000, help="steps per run (default: 100000)")
    parser.add_argument("--seeds", type=int, default=5, help="seeds per configuration (default: 5)")
    parser.add_argument("--budgets", type=int, nargs="+", default=[250, 1000, 2500], help="label budgets of part 1")
    parser.add_argument(
        "--parts",
        type=int,
        nargs="+",
        default=[1, 2, 3],
        choices=[1, 2, 3, 4, 5],
        help="parts to run (default 1 2 3; 4 and 5 only when asked)",
    )
    parser.add_argument("--query", default="random", help="the queries of part 5 (default: random)")
    parser.add_argument(
        "--levers", nargs="+", default=list(LEVERS), choices=list(LEVERS), help="part 5: the levers (default: all)"
    )
    parser.add_argument("--correctness", type=float, default=0.75, help="part 5: P = C (default 0.75)")
    parser.add_argument(
        "--advice",
        choices=["alone", "with_labels"],
        default=None,
        help="part 5: the budgets asked for advice (AdviceTeacher), alone or with the label of the action taken",
    )
    parser.add_argument(
        "--advice-others-weight",
        type=float,
        default=ADVICE_OTHERS_WEIGHT,
        help=f"part 5, with --advice: AdviceTeacher's others_weight (default {ADVICE_OTHERS_WEIGHT})",
    )
    parser.add_argument(
        "--combination",
        action="append",
        default=[],
        metavar="NAME=JSON",
        help='part 5: also a combination of settings, e.g. \'dyn+pseudo={"feedback_representation": "dynamics"}\'',
    )
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes")
    parser.add_argument("--output", type=pathlib.Path, default=pathlib.Path("benchmark_runs/learning"), help="run records")
    parser.add_argument("--results", type=pathlib.Path, default=None, help="also write one JSON line per run there")
    parser.add_argument("--plot", type=pathlib.Path, default=None, help="where to save the figure of part 1 (PNG)")
    parser.add_argument(
        "--plot-from", type=pathlib.Path, default=None, help="draw --plot from this --results file instead of running"
    )
    args = parser.parse_args()
    if args.plot_from is not None:
        if args.plot is None:
            parser.error("--plot-from needs --plot (where to save the figure)")
        plot_from_results(args.plot_from, args.plot)
        return
    if any(budget < 1 or budget > 10_000 for budget in args.budgets):
        parser.error("--budgets: each budget must be in [1, 10000] (the feedback period)")
    bench = Benchmark(args.steps, args.seeds, ResultStore(args.output), args.workers)
    groups: list[list[RunSpec]] = []
    if 1 in args.parts:
        groups += labels_needed(bench, args.budgets, args.plot)
    if 2 in args.parts:
        groups += unknown_consistency(bench)
    if 3 in args.parts:
        groups += people_like(bench)
    if 4 in args.parts:
        groups += what_limits_a_budget(bench, max(args.budgets))
    if 5 in args.parts:
        levers = {LEVERS[name][0]: LEVERS[name][1] for name in args.levers}
        levers.update({item.split("=", 1)[0]: json.loads(item.split("=", 1)[1]) for item in args.combination})
        groups += generalisation(
            bench, args.budgets, args.query, levers, args.correctness, args.advice, args.advice_others_weight
        )
    if args.results is not None:
        seen: set[str] = set()
        lines = []
        for record in (record for group in groups for record in bench.records(group)):
            if record["run_id"] not in seen:
                seen.add(record["run_id"])
                lines.append(json.dumps({**summary_line(record), "feedback": record.get("feedback")}) + "\n")
        atomic_write(args.results, lambda file: file.write("".join(lines).encode()))
        print(f"{len(lines)} runs written to {args.results}")


if __name__ == "__main__":
    main()
