"""The experiments of section 3.4 and the statistics of section 4."""

import dataclasses
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import torch as th
from scipy import stats

from sb3_policy_shaping.cli import main as cli_main
from sb3_policy_shaping.experiments.monitoring import area_under_curve
from sb3_policy_shaping.experiments.protocol import SCALES, Protocol, sample_log_uniform
from sb3_policy_shaping.experiments.report import Groups, table_1, to_csv, to_markdown, write_report
from sb3_policy_shaping.experiments.runs import RunSpec
from sb3_policy_shaping.experiments.statistics import anova_and_tukey, format_p
from sb3_policy_shaping.experiments.store import ResultStore, versions
from sb3_policy_shaping.experiments.sweep import execute_run, run_sweep
from sb3_policy_shaping.paper import SEARCH_RANGES as PAPER_RANGES

from .conftest import cli_error


def test_sampling_ranges_and_log_uniformity():
    rng = np.random.default_rng(0)
    draws = [sample_log_uniform(PAPER_RANGES, rng) for _ in range(20_000)]
    for name, (low, high) in PAPER_RANGES.items():
        values = np.array([draw[name] for draw in draws])
        assert values.min() >= low and values.max() <= high
        # log(value) is uniform on [log low, log high]: a Kolmogorov-Smirnov test, and the median is the geometric mean
        logs = (np.log(values) - math.log(low)) / (math.log(high) - math.log(low))
        assert stats.kstest(logs, "uniform").pvalue > 0.01
        # (20k draws: the standard error of the median is about 2.5% of it over three decades)
        assert np.median(values) == pytest.approx(math.sqrt(low * high), rel=0.08 if name != "attenuation" else 1e-5)
    # Not uniform in the values themselves: most learning rates lie in the lowest decades
    learning_rates = np.array([draw["feedback_learning_rate"] for draw in draws])
    assert np.mean(learning_rates < 0.005) == pytest.approx(2 / 3, abs=0.02)


def test_protocol_runs():
    protocol = Protocol(**SCALES["paper"])
    best, average = protocol.runs("best"), protocol.runs("average")
    # About 700 runs of 100k steps per experiment
    assert len(average) == 2 * 100 * 3 + 100 and len(best) == 2 * 10 * 10 * 3 + 10
    assert {spec.steps for spec in best + average} == {100_000}
    dps = [spec for spec in best if spec.algorithm == "dps"]
    assert len({spec.setting for spec in dps}) == 10
    # The same settings for every P; seeds differ between the runs of a setting
    by_setting = {}
    for spec in dps:
        by_setting.setdefault(spec.setting, set()).add(spec.hyperparameters)
    assert all(len(values) == 1 for values in by_setting.values())
    assert len({spec.seed for spec in dps if spec.setting == 0 and spec.correctness == 1.0}) == 10
    # The paper's DQN settings, and the baseline without feedback hyper-parameters, once for every P
    baseline = [spec for spec in average if spec.algorithm == "dqn"]
    assert len(baseline) == 100 and {spec.correctness for spec in baseline} == {1.0}
    assert dict(baseline[0].hyperparameters) == {"learning_rate": 1e-4, "target_update_interval": 2500}
    assert set(dict(dps[0].hyperparameters)) == {"learning_rate", "target_update_interval", *PAPER_RANGES}
    # Reproducible, and a different seed gives other settings
    assert Protocol(**SCALES["paper"]).runs("best") == best
    assert Protocol(**SCALES["paper"], seed=1).settings("best", "dps") != protocol.settings("best", "dps")
    with pytest.raises(ValueError, match="best_runs"):
        Protocol(best_runs=0)
    with pytest.raises(ValueError, match="correctness"):
        Protocol(correctness=(1.5,))


def test_auc_on_a_known_curve():
    rewards = np.array([0.0, 1.0, 0.0, 1.0, 1.0])
    cumulative = np.cumsum(rewards)  # 0, 1, 1, 2, 3
    assert area_under_curve(cumulative) == 7.0
    # A constant reward r per step for n steps: the area is r n (n + 1) / 2
    assert area_under_curve(np.cumsum(np.full(1000, 0.5))) == 0.5 * 1000 * 1001 / 2


def test_anova_and_tukey_against_hand_computation():
    groups = {
        "dps": np.array([15.0, 17.0, 16.5, 18.0, 14.5]),
        "tamer": np.array([13.0, 14.0, 15.5, 12.5, 14.0]),
        "dqn": np.array([12.0, 13.5, 13.0, 12.5, 14.0]),
    }
    result = anova_and_tukey(groups)
    samples = list(groups.values())
    k, n_total = len(samples), sum(len(s) for s in samples)
    grand_mean = np.concatenate(samples).mean()
    between = sum(len(s) * (s.mean() - grand_mean) ** 2 for s in samples) / (k - 1)
    within_ss = sum(((s - s.mean()) ** 2).sum() for s in samples)
    mse = within_ss / (n_total - k)
    f = between / mse
    assert result["anova_f"] == pytest.approx(f)
    assert result["anova_p"] == pytest.approx(stats.f.sf(f, k - 1, n_total - k))
    names = list(groups)
    for (first, second), p in result["tukey"].items():
        a, b = groups[first], groups[second]
        q = abs(a.mean() - b.mean()) / math.sqrt(mse / 2 * (1 / len(a) + 1 / len(b)))
        assert p == pytest.approx(stats.studentized_range.sf(q, k, n_total - k), rel=1e-3, abs=1e-6)
    assert list(result["tukey"]) == [(names[0], names[1]), (names[0], names[2]), (names[1], names[2])]
    assert format_p(0.0004) == "p < 0.001" and format_p(0.004) == "p < 0.005" and format_p(0.0744) == "p = 0.0744"
    assert format_p(1.0) == "p = 1"


def fake_record(spec: RunSpec, auc: float) -> dict:
    steps = [1, spec.steps]
    return {
        "run_id": spec.run_id,
        "spec": spec.to_dict(),
        "seed": spec.seed,
        "versions": {},
        "status": "ok",
        "wall_time": 0.0,
        "auc": auc,
        "final_reward": auc / spec.steps,
        "curve": {"steps": steps, "cumulative_reward": [0.0, 2 * auc / spec.steps]},
    }


def fake_run(spec: RunSpec) -> dict:
    """A stand-in for training: an AUC that depends on the algorithm, P and seed."""
    base = {"dps": 30.0, "tamer": 20.0, "dqn": 10.0}[spec.algorithm]
    return fake_record(spec, base * spec.correctness + spec.seed % 3)


SMALL_PROTOCOL = Protocol(
    steps=100, feedback_stop=50, best_settings=2, best_runs=3, average_settings=4, correctness=(1.0, 0.6)
)


def test_table_1_layout(tmp_path):
    store = ResultStore(tmp_path)
    store.write_protocol(SMALL_PROTOCOL.as_dict())
    for spec in SMALL_PROTOCOL.all_runs():
        store.write(fake_run(spec))
    written = write_report(store, SMALL_PROTOCOL)
    rows = written["tables"]["average"]
    assert [row["P"] for row in rows] == [1.0, 0.6]
    assert list(rows[0]) == [
        "P",
        "DPS",
        "n DPS",
        "DQN-TAMER",
        "n DQN-TAMER",
        "DQN (Boltzmann)",
        "n DQN (Boltzmann)",
        "p (Tukey HSD) DPS vs DQN (Boltzmann)",
        "p (Tukey HSD) DQN-TAMER vs DQN (Boltzmann)",
        "p (Tukey HSD) DPS vs DQN-TAMER",
        "p (one-way ANOVA)",
    ]
    groups = Groups(store.records())
    dps_aucs = [r["auc"] for r in groups.group("average", "dps", 1.0)[0]]
    assert rows[0]["DPS"] == pytest.approx(np.mean(dps_aucs)) and rows[0]["n DPS"] == 4
    assert rows[0]["n DQN (Boltzmann)"] == 4  # as many baseline runs as settings, shared by every P
    assert rows[0]["p (one-way ANOVA)"] < 0.001
    markdown = (tmp_path / "report" / "table1_average.md").read_text()
    assert markdown.splitlines()[0].startswith("| P | DPS |") and "p < 0.001" in markdown
    # The written tables name the test behind each p-value: Tukey HSD for the pairs, one-way ANOVA for all
    header = markdown.splitlines()[0]
    assert "| p (Tukey HSD) DPS vs DQN (Boltzmann) |" in header and header.endswith("| p (one-way ANOVA) |")
    csv_header = (tmp_path / "report" / "table1_best.csv").read_text().splitlines()[0]
    assert csv_header.startswith("P,DPS,n DPS,") and csv_header.endswith(",p (Tukey HSD) DPS vs DQN-TAMER,p (one-way ANOVA)")
    assert all(" vs " not in column or column.startswith("p (Tukey HSD) ") for column in csv_header.split(","))
    assert (tmp_path / "report" / "figure3_best.png").stat().st_size > 10_000
    best = written["tables"]["best_settings"]
    assert {row["algorithm"] for row in best} == {"DPS", "DQN-TAMER"} and all(row["runs"] == 3 for row in best)
    assert written["missing"] == {"missing": [], "failed": []}
    assert to_markdown([]) == "(no completed runs)\n" and to_csv([]) == ""
    assert table_1(Groups([]), "best", ["dps"], [1.0])[0]["n DPS"] == 0


def test_resume_runs_nothing_twice_and_loses_nothing(tmp_path):
    store = ResultStore(tmp_path)
    specs = SMALL_PROTOCOL.all_runs()
    calls = []

    def interrupted(spec):
        if len(calls) == 10:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the sweep
        calls.append(spec.run_id)
        return fake_run(spec)

    with pytest.raises(KeyboardInterrupt):
        run_sweep(specs, store, workers=1, progress=False, run_function=interrupted)
    assert len(store.records()) == 10
    second_calls = []

    def counting(spec):
        second_calls.append(spec.run_id)
        return fake_run(spec)

    counts = run_sweep(specs, store, workers=1, progress=False, run_function=counting)
    assert counts == {"total": len(specs), "skipped": 10, "ok": len(specs) - 10, "error": 0}
    assert not set(calls) & set(second_calls)
    assert sorted(calls + second_calls) == sorted(spec.run_id for spec in specs)
    assert run_sweep(specs, store, workers=1, progress=False, run_function=counting)["skipped"] == len(specs)


def test_a_crashing_run_is_recorded_and_the_sweep_goes_on(tmp_path):
    store = ResultStore(tmp_path)
    good = RunSpec("dqn", seed=0, steps=60, experiment="average")
    bad = RunSpec("dps", seed=1, steps=60, hyperparameters=(("consistency", 2.0),), experiment="average")
    counts = run_sweep([bad, good], store, workers=1, progress=False)
    assert counts["ok"] == 1 and counts["error"] == 1
    record = store.read(bad)
    assert record["status"] == "error" and "consistency must be in [0, 1]" in record["error"]
    assert store.read(good)["status"] == "ok"
    assert store.read(good)["versions"] == versions()
    assert not store.is_done(bad)  # run again on resume


def test_sweep_end_to_end_and_resume_after_a_kill(tmp_path):
    """A smoke-scale sweep from the command line, killed half way, then resumed: nothing lost or run twice."""
    output = tmp_path / "sweep"
    command = [sys.executable, "-m", "sb3_policy_shaping", "sweep", "--scale", "smoke", "--output", str(output)]
    command += ["--correctness", "1.0", "0.6", "--workers", "2", "--quiet", "--steps", "200"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    runs_dir = output / "runs"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(runs_dir.glob("*.json"))) < 6:
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    before = {path.name: path.read_text() for path in runs_dir.glob("*.json")}
    assert len(before) >= 6
    assert all(json.loads(text)["status"] == "ok" for text in before.values())  # no half-written record

    assert cli_main(command[3:]) == 0
    after = {path.name: path.read_text() for path in runs_dir.glob("*.json")}
    # Every record written before the kill is kept as it was (not run again)
    assert all(after[name] == text for name, text in before.items())
    protocol = Protocol(**{**SCALES["smoke"], "steps": 200, "correctness": (1.0, 0.6)})
    assert len(after) == len(protocol.all_runs())
    assert (output / "report" / "table1_best.md").exists() and (output / "report" / "figure3_average.png").exists()
    # report on its own, and a refusal to mix protocols in one folder
    assert cli_main(["report", "--output", str(output)]) == 0
    with pytest.raises(SystemExit, match="another protocol"):
        cli_main(["sweep", "--scale", "smoke", "--output", str(output), "--steps", "300", "--quiet"])


def test_ray_backend_gives_the_same_aucs_as_local(tmp_path):
    import ray  # a test extra: installed wherever the tests run

    specs = [
        RunSpec("dps", seed=1, steps=100, correctness=0.75, feedback_stop=60, experiment="best"),
        RunSpec("dqn", seed=0, steps=100, experiment="best"),
    ]
    local = ResultStore(tmp_path / "local")
    run_sweep(specs, local, backend="local", workers=2, progress=False)
    try:  # ("local": not a cluster that `ray start` left on the machine, which takes no num_cpus)
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    except (RuntimeError, ConnectionError, OSError) as error:  # a machine where Ray cannot start at all
        pytest.skip(f"a local Ray instance cannot start here: {error}")
    try:
        remote = ResultStore(tmp_path / "ray")
        counts = run_sweep(specs, remote, backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert counts["ok"] == 2
    for spec in specs:
        assert remote.read(spec)["auc"] == local.read(spec)["auc"]
        assert remote.read(spec)["curve"] == local.read(spec)["curve"]


@pytest.mark.timeout(120)  # (joining the cluster would wait for it, not fail)
def test_ray_backend_without_an_address_starts_its_own_instance_beside_a_cluster(tmp_path, monkeypatch, capsys):
    import ray

    # The address of a cluster that `ray start` left, as Ray finds it (RAY_ADDRESS is looked up first): here one
    # where nothing answers, so that joining it cannot pass
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{probe.getsockname()[1]}")
    assert not ray.is_initialized()
    counts = run_sweep([RunSpec("dqn", seed=0, steps=100, experiment="best")], ResultStore(tmp_path), backend="ray")
    assert counts["ok"] == 1
    assert "sweep: Ray tasks on a local Ray instance of its own" in capsys.readouterr().out
    assert not ray.is_initialized()  # shut down: it was the sweep's


def test_execute_run_record(tmp_path):
    record = execute_run(RunSpec("tamer", seed=0, steps=120, correctness=0.6, feedback_stop=50))
    assert record["status"] == "ok" and record["seed"] == 0
    assert record["curve"]["steps"][-1] == 120 and len(record["curve"]["steps"]) == 120
    assert record["spec"]["correctness"] == 0.6
    assert set(record["versions"]) >= {"python", "stable_baselines3", "torch"}
    # The AUC and final reward are those of the recorded curve (every step of it: 120 points)
    curve = np.array(record["curve"]["cumulative_reward"])
    assert record["auc"] == pytest.approx(area_under_curve(curve)) and record["final_reward"] == curve[-1]
    # On CartPole every step pays 1: the cumulative reward is t, the AUC 1 + 2 + ... + 120
    cartpole = execute_run(RunSpec("dqn", seed=0, steps=120, env_id="CartPole-v1"))
    assert cartpole["curve"]["cumulative_reward"] == list(range(1, 121))
    assert cartpole["final_reward"] == 120 and cartpole["auc"] == 120 * 121 / 2


def test_cli_help_and_train(tmp_path, capsys):
    for command in (["--help"], ["train", "--help"], ["sweep", "--help"], ["report", "--help"], ["train-oracle", "--help"]):
        with pytest.raises(SystemExit) as exit_info:
            cli_main(command)
        assert exit_info.value.code == 0
    assert "--best-settings" in capsys.readouterr().out
    assert (
        cli_main(["train", "--algorithm", "dps", "--steps", "120", "--feedback-stop", "60", "--save", str(tmp_path / "m")])
        == 0
    )
    assert "cumulative reward" in capsys.readouterr().out and (tmp_path / "m.zip").exists()
    queried = ["train", "--steps", "150", "--feedback-stop", "100", "--query", "random", "--budget", "30"]
    assert cli_main([*queried, "--correctness", "0.8", "--consistency", "auto"]) == 0
    out = capsys.readouterr().out
    assert "feedback: 30 labels, 30 queries, estimated consistency NoisyTeacher 0." in out
    assert "feedback_budget must be at most the feedback period (feedback_stop = 100" in cli_error(
        capsys, [*queried[:-1], "300"]
    )
    assert "argument --steps: expected an integer >= 1, got -5" in cli_error(capsys, ["train", "--steps", "-5"])
    assert "--hp: PolicyShapingDQN has no parameter 'learnin_rate'; did you mean learning_rate?" in cli_error(
        capsys, ["train", "--steps", "10", "--hp", "learnin_rate=0.1"]
    )
    with pytest.raises(SystemExit):
        cli_main(["train", "--consistency", "sometimes"])
    assert "expected a number in [0, 1] or 'auto'" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="no sweep"):
        cli_main(["report", "--output", str(tmp_path / "nothing")])


def test_runs_with_people_like_teachers_and_panels(reacher_oracle):
    from sb3_policy_shaping.experiments.runs import build_teacher
    from sb3_policy_shaping.teachers import BoltzmannRationalTeacher, DelayedTeacher, SparseTeacher, TeacherPanel

    options = (("credit_delay", 2), ("delay_steps", 2), ("jitter_steps", 1), ("rationality", 1.0), ("sparse_rate", 0.3))
    spec = RunSpec("dps", 3, 400, 0.75, feedback_stop=300, teacher=options)
    assert RunSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    # Records made before runs had a teacher option read back as the plain noisy oracle
    old = spec.to_dict()
    del old["teacher"]
    assert RunSpec.from_dict(old).teacher == ()
    teacher = build_teacher(spec, reacher_oracle)
    assert isinstance(teacher, DelayedTeacher) and isinstance(teacher.teacher, SparseTeacher)
    assert isinstance(teacher.teacher.teacher, BoltzmannRationalTeacher)
    panel = build_teacher(RunSpec("dps", 0, teacher=(("panel", [0.9, 0.6]),)), reacher_oracle)
    assert isinstance(panel, TeacherPanel) and [t.correctness for t in panel.teachers] == [0.9, 0.6]
    with pytest.raises(ValueError, match="teacher: unknown option 'rate'"):
        build_teacher(RunSpec("dps", 0, teacher=(("rate", 0.3),)), reacher_oracle)
    record = execute_run(spec)
    assert record["status"] == "ok", record.get("error")
    feedback = record["feedback"]
    # About 30% of the 300 steps labelled, by a teacher about 75% right on them
    assert 50 <= feedback["labels"] <= 130 and feedback["queries"] == 300
    assert 0.55 <= feedback["teacher_correctness"] <= 0.95
    # The other reading of section 3.4: a label every 10 steps (steps 0, 10, ..., 290: 30 labels)
    periodic = execute_run(RunSpec("dps", 3, 400, 0.75, feedback_stop=300, teacher=(("label_every", 10),)))
    assert periodic["status"] == "ok", periodic.get("error")
    assert periodic["feedback"]["labels"] == 30 and periodic["feedback"]["queries"] == 300


def test_the_batched_engine_records_runs_as_the_sb3_path_does(tmp_path):
    from sb3_policy_shaping.experiments.sweep import batchable, execute_batch, make_batches

    specs = [
        RunSpec("dps", seed, 300, 0.75, feedback_stop=150, hyperparameters=(("feedback_l2", 1e-3 * (seed + 1)),))
        for seed in range(3)
    ]
    specs += [RunSpec("dqn", seed, 300) for seed in range(2)]
    specs += [RunSpec("ps_qrdqn", 0, 200, feedback_stop=100), RunSpec("dps", 9, 200, teacher=(("sparse_rate", 0.5),))]
    assert [batchable(spec) for spec in specs] == [True] * 5 + [False, False]
    periodic = RunSpec("dps", 9, 200, teacher=(("label_every", 10),))
    # (a teacher option of its own: not in the batch of runs that differ from it by nothing else)
    assert batchable(periodic) and len(make_batches([periodic, RunSpec("dps", 8, 200)], batch_size=8)) == 2
    assert len(make_batches([periodic, dataclasses.replace(periodic, seed=8)], batch_size=8)) == 1
    # Runs that differ by a per-run hyper-parameter share a batch; those of another algorithm or length do not
    batches = make_batches(specs[:5], batch_size=2)
    assert sorted(len(batch) for batch in batches) == [1, 2, 2] and all(len({s.algorithm for s in b}) == 1 for b in batches)
    store = ResultStore(tmp_path)
    one_by_one = []

    def sb3_run(spec):
        one_by_one.append(spec.run_id)
        return execute_run(spec)

    counts = run_sweep(specs, store, workers=1, progress=False, engine="batched", batch_size=4, run_function=sb3_run)
    assert counts == {"total": 7, "skipped": 0, "ok": 7, "error": 0}
    assert sorted(one_by_one) == sorted(spec.run_id for spec in specs[5:])
    for spec in specs[:3]:
        record = store.read(spec)
        assert record["engine"] == "batched" and record["device"] == "cpu" and record["batch"] == [s.run_id for s in specs[:3]]
        assert record["feedback"]["labels"] == record["feedback"]["queries"] == 150
        assert record["curve"]["cumulative_reward"][-1] == record["final_reward"]
        assert len(record["curve"]["steps"]) > 0 and record["auc"] >= 0 and RunSpec.from_dict(record["spec"]) == spec
    # Resumed: nothing runs again
    assert run_sweep(specs, store, workers=1, progress=False, engine="batched", run_function=sb3_run)["skipped"] == 7
    # A batch that crashes is recorded for each of its runs
    broken = [RunSpec("dps", 0, 50, hyperparameters=(("feedback_gradient_steps", 0),))]
    records = execute_batch(broken)
    assert records[0]["status"] == "error" and "feedback_gradient_steps" in records[0]["error"]
    with pytest.raises(ValueError, match="engine must be one of 'batched', 'sb3'"):
        run_sweep(specs, store, engine="fast")
    with pytest.raises(ValueError, match="device: only the batched engine"):
        run_sweep(specs, store, engine="sb3", device="cuda")
    with pytest.raises(ValueError, match="device must be 'cpu' or 'cuda'"):
        run_sweep(specs, store, engine="batched", device="tpu")
    with pytest.raises(ValueError, match="Ray backend's tasks ask for CPUs only"):
        run_sweep(specs, store, engine="batched", backend="ray", device="cuda")


def test_a_run_can_have_another_saved_dqn_as_its_oracle(tmp_path):
    from stable_baselines3 import DQN

    from sb3_policy_shaping.experiments.runs import load_oracle, make_model
    from sb3_policy_shaping.experiments.sweep import batchable, execute_batch

    DQN("MlpPolicy", "DiscreteSparseReacher-v0", seed=0, policy_kwargs=dict(net_arch=[8])).save(tmp_path / "small")
    spec = RunSpec("dps", 0, 200, 0.75, feedback_stop=100, teacher=(("oracle", str(tmp_path / "small.zip")),))
    assert load_oracle(spec).model.policy.net_arch == [8] and load_oracle(RunSpec("dps", 0)).model.policy.net_arch == [
        256,
        256,
    ]
    _, teacher, _ = make_model(spec)
    assert teacher.teacher.model.policy.net_arch == [8] and teacher.correctness == 0.75
    assert batchable(spec) and batchable(dataclasses.replace(spec, teacher=(*spec.teacher, ("label_every", 10))))
    for record in (execute_run(spec), execute_batch([spec, dataclasses.replace(spec, seed=1)])[0]):
        assert record["status"] == "ok", record.get("error")
        assert record["feedback"]["labels"] == 100
    # A path with no saved DQN: the run's error says so (the batch's too)
    missing = dataclasses.replace(spec, teacher=(("oracle", str(tmp_path / "none.zip")),))
    for record in (execute_run(missing), execute_batch([missing])[0]):
        assert record["status"] == "error" and "oracle: no saved model at" in record["error"]


def test_a_batch_shares_one_oracle_among_its_noisy_teachers(reacher_oracle):
    from sb3_policy_shaping.experiments.runs import build_teacher
    from sb3_policy_shaping.experiments.sweep import share_oracle
    from sb3_policy_shaping.teachers import NoisyTeacher, PeriodicTeacher

    plain = RunSpec("dps", 0, 200, 0.6)
    periodic = RunSpec("dps", 1, 200, 0.6, teacher=(("label_every", 10),))
    teachers = [build_teacher(spec, lambda observations, actions: actions * 0.0) for spec in (plain, periodic)]
    share_oracle(teachers, reacher_oracle)
    # The noisy teachers keep their noise (P = 0.6) and get the oracle, inside the periodic wrapper too
    assert type(teachers[0]) is NoisyTeacher and teachers[0].teacher is reacher_oracle
    assert type(teachers[1]) is PeriodicTeacher and type(teachers[1].teacher) is NoisyTeacher
    assert teachers[1].teacher.teacher is reacher_oracle and teachers[1].teacher.correctness == 0.6
    with pytest.raises(ValueError, match="noisy oracles as teachers"):
        share_oracle([PeriodicTeacher(reacher_oracle, 10)], reacher_oracle)


def test_sweep_command_with_the_batched_engine(tmp_path, capsys):
    output = tmp_path / "sweep"
    command = ["sweep", "--scale", "smoke", "--output", str(output), "--steps", "200", "--quiet", "--workers", "1"]
    assert cli_main([*command, "--engine", "batched", "--batch-size", "8"]) == 0
    records = ResultStore(output).records()
    assert records and all(record["status"] == "ok" for record in records)
    assert {record.get("engine") for record in records} == {"batched"}
    assert "Table 1, experiment 'best'" in capsys.readouterr().out and (output / "report").is_dir()
    # A device that is not there is refused before anything is written
    elsewhere = tmp_path / "elsewhere"
    if not th.cuda.is_available():
        with pytest.raises(SystemExit, match="torch finds no CUDA device"):
            cli_main(["sweep", "--scale", "smoke", "--output", str(elsewhere), "--device", "cuda"])
    with pytest.raises(SystemExit, match="only the batched engine runs there"):
        cli_main(["sweep", "--scale", "smoke", "--output", str(elsewhere), "--device", "cpu:0", "--engine", "sb3"])
    assert not elsewhere.exists()
