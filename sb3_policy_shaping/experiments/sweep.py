"""
Running many runs: in local processes (the default) or as Ray tasks, recording each as it ends. With the batched
engine, the runs it implements (DPS, DQN-TAMER and the Boltzmann DQN on DiscreteSparseReacher-v0, every step labelled:
its table, ``sb3_policy_shaping.engine.ENGINE_SUPPORT``) go in batches of up to ``batch_size`` runs trained in
lockstep, each batch recorded as it ends; the others run one by one through the SB3 classes.
"""

import functools
import multiprocessing
import os
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from sb3_policy_shaping.checks import check_choice, check_positive_int
from sb3_policy_shaping.experiments.monitoring import episode_summary
from sb3_policy_shaping.experiments.runs import (
    RunSpec,
    algorithm_registry,
    build_teacher,
    feedback_summary,
    load_oracle,
    make_model,
    train_run,
)
from sb3_policy_shaping.experiments.store import ResultStore, subsample_curve, versions


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Train one run and return its record; a crash is caught and recorded with its error."""
    start = time.perf_counter()
    record: dict[str, Any] = {"run_id": spec.run_id, "spec": spec.to_dict(), "seed": spec.seed, "versions": versions()}
    try:
        result = train_run(spec)
    except Exception as error:  # recorded, and the sweep goes on
        record.update(status="error", error=f"{type(error).__name__}: {error}", traceback=traceback.format_exc())
        record["wall_time"] = time.perf_counter() - start
        return record
    steps, values = subsample_curve(result.cumulative_rewards)
    record.update(
        status="ok",
        wall_time=result.wall_time,
        auc=result.auc,
        final_reward=result.final_reward,
        curve={"steps": steps, "cumulative_reward": values},
        **episode_summary(result.episode_returns, result.episode_ends, spec.steps),
    )
    if result.feedback:
        record["feedback"] = result.feedback
    return record


ENGINES = ("batched", "sb3")


def _no_label(observations: Any, actions: Any) -> Any:
    raise AssertionError("a stand-in oracle is never asked")


def batch_refusal(spec: RunSpec) -> str | None:
    """
    Why the batched engine does not implement the run, in the words of its table (``engine.ENGINE_SUPPORT``) on the
    arguments ``make_model`` builds the run's model with; ``None`` where it implements it.
    """
    from sb3_policy_shaping.engine import check_batchable_arguments
    from sb3_policy_shaping.teachers import CallableTeacher

    registry = algorithm_registry()
    if spec.algorithm not in registry:
        return f"algorithm: no such algorithm, got {spec.algorithm!r}"
    _, algorithm, uses_feedback = registry[spec.algorithm]
    if spec.env_kwargs:
        return f"env_kwargs: the batched engine runs its env as registered, got {dict(spec.env_kwargs)}"
    arguments = {
        "policy": "MlpPolicy",
        "env": spec.env_id,
        "seed": spec.seed,
        "tensorboard_log": spec.tensorboard_log,
        **dict(spec.hyperparameters),
    }
    if uses_feedback:
        if "credit_delay" in dict(spec.teacher):
            return "teacher: credit_delay asks for a callback of learn(), which the batched engine implements none of"
        try:
            # (any oracle is a QValueOracle, which the table takes as it takes a plain function: a stand-in saves
            # loading it)
            arguments["teacher"] = build_teacher(spec, CallableTeacher(_no_label))
        except (AttributeError, TypeError, ValueError) as error:
            return f"teacher: {error}"
        arguments["feedback_stop"] = spec.feedback_stop
    try:
        check_batchable_arguments(algorithm, arguments)
    except ValueError as error:
        return str(error)
    return None


def batchable(spec: RunSpec) -> bool:
    """Whether the batched engine implements the run (see ``batch_refusal``), else it goes through the SB3 classes."""
    return batch_refusal(spec) is None


def make_batches(specs: Sequence[RunSpec], batch_size: int) -> list[list[RunSpec]]:
    """The runs in batches of at most ``batch_size`` runs that share everything but their seed, P and the settings
    the batched engine reads run by run (``engine.support.PER_RUN_SETTINGS``)."""
    from sb3_policy_shaping.engine.support import PER_RUN_SETTINGS

    groups: dict[tuple, list[RunSpec]] = {}
    for spec in specs:
        shared = tuple(sorted((k, repr(v)) for k, v in spec.hyperparameters if k not in PER_RUN_SETTINGS))
        groups.setdefault((spec.algorithm, spec.steps, spec.feedback_stop, shared, repr(spec.teacher)), []).append(spec)
    return [group[i : i + batch_size] for group in groups.values() for i in range(0, len(group), batch_size)]


def share_oracle(teachers: Sequence[Any], oracle: Any) -> None:
    """
    Give every run's noisy teacher (a ``NoisyTeacher``, or the one a ``PeriodicTeacher`` wraps) the same oracle, so
    that the batched engine takes the oracle's labels of the whole batch in one product.
    """
    from sb3_policy_shaping.teachers import NoisyTeacher, PeriodicTeacher

    for teacher in teachers:
        noisy = teacher.teacher if type(teacher) is PeriodicTeacher else teacher
        if type(noisy) is not NoisyTeacher:
            raise ValueError(f"teachers: the batched engine's runs have noisy oracles as teachers, got {teacher!r}")
        noisy.teacher = oracle


def execute_batch(specs: Sequence[RunSpec], device: str = "cpu") -> list[dict[str, Any]]:
    """
    Train runs together with the batched engine and return their records (as ``execute_run``'s, with the engine,
    the device and the batch); a crash is recorded for every run of the batch.

    :param specs: the runs (see ``make_batches``)
    :param device: where the batched networks run ("cpu" or "cuda")
    """
    import torch as th

    from sb3_policy_shaping.engine import train_in_lockstep
    from sb3_policy_shaping.experiments.monitoring import area_under_curve

    th.set_num_threads(1)
    start = time.perf_counter()
    batch_ids = [spec.run_id for spec in specs]
    records = [
        {
            "run_id": spec.run_id,
            "spec": spec.to_dict(),
            "seed": spec.seed,
            "versions": versions(),
            "engine": "batched",
            "device": device,
        }
        for spec in specs
    ]
    try:
        built = [make_model(spec, **_buffer_for(spec)) for spec in specs]
        models = [model for model, _, _ in built]
        teachers = [teacher for _, teacher, _ in built]
        if teachers[0] is not None:
            share_oracle(teachers, load_oracle(specs[0]))  # (a batch's runs have the same teacher options)
        result = train_in_lockstep(models, specs[0].steps, None if teachers[0] is None else teachers, device=device)
    except Exception as error:  # recorded, and the sweep goes on
        for record in records:
            record.update(status="error", error=f"{type(error).__name__}: {error}", traceback=traceback.format_exc())
            record["wall_time"] = (time.perf_counter() - start) / len(specs)
        return records
    for run, (record, model, teacher) in enumerate(zip(records, models, teachers)):
        cumulative = result.cumulative_rewards[run]
        steps, values = subsample_curve(cumulative)
        record.update(
            status="ok",
            wall_time=result.wall_time / len(specs),  # (its share of the batch's time)
            batch=batch_ids,
            auc=area_under_curve(cumulative),
            final_reward=float(cumulative[-1]) if len(cumulative) else 0.0,
            curve={"steps": steps, "cumulative_reward": values},
            **episode_summary(result.episode_returns[run], result.episode_ends[run], specs[0].steps),
        )
        summary = feedback_summary(model, teacher)
        if summary:
            record["feedback"] = summary
    return records


def _buffer_for(spec: RunSpec) -> dict[str, Any]:
    # A replay buffer no larger than the run needs (the default holds 1,000,000 transitions, for every run of a batch)
    return {} if "buffer_size" in dict(spec.hyperparameters) else {"buffer_size": max(spec.steps, 1)}


def _as_records(run_function: Callable[[RunSpec], dict[str, Any]], spec: RunSpec) -> list[dict[str, Any]]:
    return [run_function(spec)]


def check_sweep_device(device: str, engine: str, backend: str) -> None:
    """A ``ValueError`` unless a sweep with this engine and backend can run its networks on ``device``."""
    if device == "cpu":
        return
    from sb3_policy_shaping.engine import check_engine_device

    if engine != "batched":
        raise ValueError(f"device: only the batched engine runs there ({device!r}), not engine={engine!r} (the CPU)")
    if backend == "ray":
        raise ValueError(f"device: the Ray backend's tasks ask for CPUs only, so they cannot run on {device!r}; use local")
    check_engine_device(device)


def run_sweep(
    specs: Iterable[RunSpec],
    store: ResultStore,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    run_function: Callable[[RunSpec], dict[str, Any]] = execute_run,
    engine: str = "sb3",
    batch_size: int = 64,
    batch_function: Callable[..., list[dict[str, Any]]] = execute_batch,
    device: str = "cpu",
) -> dict[str, int]:
    """
    Run every spec that has no successful record in ``store`` yet and record each one as it ends.

    :param specs: the runs
    :param store: where the records go (and where finished runs are looked up, to resume)
    :param backend: "local" (a process pool, one torch thread per process) or "ray" (Ray tasks)
    :param workers: parallel processes of the local backend (default: the number of cores)
    :param address: the Ray cluster to connect to (``"auto"``: the one ``ray start`` started on this machine;
        default: a Ray instance of the sweep's own, even where a cluster runs)
    :param progress: show a progress bar over runs, with an ETA
    :param run_function: what runs one spec through the SB3 classes (tests replace it)
    :param engine: ``"batched"`` (the runs it can train in lockstep batches, see ``batchable``; the others through
        the SB3 classes) or ``"sb3"`` (every run through the SB3 classes)
    :param batch_size: the most runs of one batch (``"batched"``)
    :param batch_function: what trains one batch (tests replace it; given ``device=`` when it is not "cpu")
    :param device: where the batched engine's networks run: "cpu" (the default) or "cuda" (checked before any run)
    :return: counts of runs: total, skipped (already done), ok, error
    """
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    check_choice(engine, "engine", ENGINES)
    check_positive_int(batch_size, "batch_size")
    if device != "cpu":
        check_sweep_device(device, engine, backend)
        batch_function = functools.partial(batch_function, device=device)
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    specs = list(specs)
    todo = [spec for spec in specs if not store.is_done(spec)]
    counts = {"total": len(specs), "skipped": len(specs) - len(todo), "ok": 0, "error": 0}
    if not todo:
        return counts
    jobs: list[tuple[Callable[..., list[dict[str, Any]]], Any]] = []
    if engine == "batched":
        jobs += [(batch_function, batch) for batch in make_batches([s for s in todo if batchable(s)], batch_size)]
        todo_one_by_one = [spec for spec in todo if not batchable(spec)]
    else:
        todo_one_by_one = todo
    jobs += [(functools.partial(_as_records, run_function), spec) for spec in todo_one_by_one]
    bar = _progress_bar(len(todo), progress)
    try:
        # (CUDA, once initialised by the device check, does not survive a fork: such workers are spawned)
        results = _run_local(jobs, workers, spawn=device != "cpu") if backend == "local" else _run_ray(jobs, address)
        for record in (record for records in results for record in records):
            store.write(record)
            counts[record["status"]] += 1
            if bar is not None:
                bar.set_postfix_str(f"{record['run_id']}: {record['status']}")
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return counts


def _progress_bar(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="run", desc="runs", smoothing=0.1)


def _run_local(jobs: list[tuple[Callable[..., list[dict]], Any]], workers: int, spawn: bool = False) -> Iterable[list[dict]]:
    if workers == 1:
        yield from (function(argument) for function, argument in jobs)
        return
    algorithm_registry()  # import every algorithm before the workers fork
    context = multiprocessing.get_context("spawn") if spawn else None
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = [pool.submit(function, argument) for function, argument in jobs]
        try:
            for future in as_completed(futures):
                yield future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _call(function: Callable[..., list[dict]], argument: Any) -> list[dict]:
    return function(argument)


def _run_ray(jobs: list[tuple[Callable[..., list[dict]], Any]], address: str | None) -> Iterable[list[dict]]:
    try:
        import ray
    except ImportError as error:
        raise ImportError("the Ray backend needs ray: pip install 'sb3-policy-shaping[ray]'") from error
    started_here = not ray.is_initialized()
    if started_here:
        # Without an address, a Ray instance of the sweep's own: "local" ignores a cluster that `ray start` left
        # (RAY_ADDRESS, /tmp/ray/ray_current_cluster), which address=None would join unasked
        ray.init(address=address or "local", ignore_reinit_error=True, log_to_driver=False)
        where = "a local Ray instance of its own" if address is None else f"the Ray cluster at {address!r}"
    else:
        where = "the Ray instance this process had already initialised"
    print(f"sweep: Ray tasks on {where}", flush=True)
    remote = ray.remote(num_cpus=1)(_call)
    pending = [remote.remote(function, argument) for function, argument in jobs]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        for ref in pending:
            ray.cancel(ref)
        if started_here:
            ray.shutdown()
