"""Running many runs: in local processes (the default) or as Ray tasks, recording each as it ends."""

import os
import time
import traceback
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from sb3_policy_shaping.experiments.runs import RunSpec, algorithm_registry, train_run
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
    )
    if result.feedback:
        record["feedback"] = result.feedback
    return record


def run_sweep(
    specs: Iterable[RunSpec],
    store: ResultStore,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    run_function: Callable[[RunSpec], dict[str, Any]] = execute_run,
) -> dict[str, int]:
    """
    Run every spec that has no successful record in ``store`` yet and record each one as it ends.

    :param specs: the runs
    :param store: where the records go (and where finished runs are looked up, to resume)
    :param backend: "local" (a process pool, one torch thread per process) or "ray" (Ray tasks)
    :param workers: parallel processes of the local backend (default: the number of cores)
    :param address: the Ray cluster to connect to (default: start a local Ray instance)
    :param progress: show a progress bar over runs, with an ETA
    :param run_function: what runs one spec (tests replace it)
    :return: counts of runs: total, skipped (already done), ok, error
    """
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    specs = list(specs)
    todo = [spec for spec in specs if not store.is_done(spec)]
    counts = {"total": len(specs), "skipped": len(specs) - len(todo), "ok": 0, "error": 0}
    if not todo:
        return counts
    bar = _progress_bar(len(todo), progress)
    try:
        records = _run_local(todo, workers, run_function) if backend == "local" else _run_ray(todo, address, run_function)
        for record in records:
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


def _run_local(specs: list[RunSpec], workers: int, run_function: Callable[[RunSpec], dict[str, Any]]) -> Iterable[dict]:
    if workers == 1:
        yield from (run_function(spec) for spec in specs)
        return
    algorithm_registry()  # import every algorithm before the workers fork
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_function, spec) for spec in specs]
        try:
            for future in as_completed(futures):
                yield future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _run_ray(specs: list[RunSpec], address: str | None, run_function: Callable[[RunSpec], dict[str, Any]]) -> Iterable[dict]:
    try:
        import ray
    except ImportError as error:
        raise ImportError("the Ray backend needs ray: pip install 'sb3-policy-shaping[ray]'") from error
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_function)
    pending = [remote.remote(spec) for spec in specs]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        for ref in pending:
            ray.cancel(ref)
        if started_here:
            ray.shutdown()
