"""
sb3-policy-shaping: the paper's experiments from the command line.

    sb3-policy-shaping train --algorithm dps --correctness 0.75 --steps 100000
    sb3-policy-shaping sweep --scale demo --output runs/demo          # run it again to resume
    sb3-policy-shaping report --output runs/demo
    sb3-policy-shaping train-oracle --steps 200000                    # the options of teachers/train_oracle.py
    sb3-policy-shaping teach --env DiscreteSparseReacher-v0 --steps 20000 --feedback-steps 3000   # you teach, in a browser
    sb3-policy-shaping replay-feedback my_feedback.jsonl              # what a recorded teaching holds

(also ``python -m sb3_policy_shaping ...``). ``<command> --help`` explains every option.
"""

import argparse
import dataclasses
import difflib
import json
import os
import pathlib
import signal
import sys
from collections.abc import Callable
from typing import Any, NoReturn, TypeVar

from sb3_policy_shaping.common.queries import QUERY_STRATEGIES
from sb3_policy_shaping.envs import SPARSE_REACHER_ID
from sb3_policy_shaping.experiments.protocol import EXPERIMENTS, SCALES, Protocol
from sb3_policy_shaping.experiments.runs import RunSpec, algorithm_parameters, algorithm_registry, parse_hyperparameters
from sb3_policy_shaping.paper import FEEDBACK_STOP, SEARCH_RANGES, STEPS
from sb3_policy_shaping.teachers.oracles import ADVICE_OTHERS_WEIGHT

T = TypeVar("T")


class CommandLineParser(argparse.ArgumentParser):
    """argparse's parser, whose errors are one line (the option and what it accepts) and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def checked_option(convert: Callable[[str], T], accepted: str, accepts: Callable[[T], bool]) -> Callable[[str], T]:
    """An option's type: ``convert`` of the text, which ``accepts`` takes, else an error saying it expected ``accepted``."""

    def parse(text: str) -> T:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {accepted}, got {text!r}") from None
        if not accepts(value):
            raise argparse.ArgumentTypeError(f"expected {accepted}, got {text}")
        return value

    return parse


def integer_in(low: int, high: int | None = None) -> Callable[[str], int]:
    """An option's type: an integer in [low, high] (no upper bound without ``high``; ``1_000`` reads as 1000)."""
    return checked_option(
        lambda text: int(text.replace("_", "")),
        f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]",
        lambda value: value >= low and (high is None or value <= high),
    )


def number_above(low: float, inclusive: bool = False) -> Callable[[str], float]:
    """An option's type: a finite number > low (>= low with ``inclusive``)."""
    return checked_option(
        float,
        f"a number {'>=' if inclusive else '>'} {low:g}",
        lambda value: (value >= low if inclusive else value > low) and value != float("inf"),
    )


def number_in(low: float, high: float) -> Callable[[str], float]:
    """An option's type: a number in [low, high]."""
    return checked_option(float, f"a number in [{low:g}, {high:g}]", lambda value: low <= value <= high)


def check_hyperparameter_names(parser: argparse.ArgumentParser, names: list[str], algorithm: str) -> None:
    """``--hp``: every name must be a parameter of the algorithm's constructor (the nearest one is suggested)."""
    _, algorithm_class, _ = algorithm_registry()[algorithm]
    set_by_the_command = {"policy", "env", "teacher", "seed", "feedback_stop", "tensorboard_log"}
    parameters = algorithm_parameters(algorithm_class) - set_by_the_command
    known = sorted(name for name in parameters if not name.startswith("_") and name != "kwargs")
    for name in names:
        if name not in known:
            nearest = difflib.get_close_matches(name, known, n=1)
            hint = f"; did you mean {nearest[0]}?" if nearest else f"; known: {', '.join(known)}"
            parser.error(f"--hp: {algorithm_class.__name__} has no parameter {name!r}{hint}")


def consistency_argument(text: str) -> float | str:
    """``--consistency``: a number in [0, 1], or ``auto`` (estimated from the labels)."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1] or 'auto', got {text!r}") from None


def query_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The algorithm's query settings given on the command line (``--query``, ``--budget``)."""
    kwargs: dict[str, Any] = {}
    if args.query is not None:
        kwargs["feedback_query"] = args.query
    if args.budget is not None:
        kwargs["feedback_budget"] = args.budget
    return kwargs


def add_query_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--query",
        choices=(*QUERY_STRATEGIES, "auto"),
        default=None,
        help="which steps are asked about: every_step, random or uncertainty (DPS), within --budget; auto (default): "
        "every step without a budget, else the measured best way to spend it (uncertainty for DPS, random for TAMER)",
    )
    parser.add_argument(
        "--budget", type=integer_in(1), default=None, help="labels asked for in the feedback period (default: no limit)"
    )


def add_env_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--env", default=SPARSE_REACHER_ID, help=f"a registered Gymnasium env, Discrete actions (default: {SPARSE_REACHER_ID})"
    )
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="NAME=VALUE", help="keyword arguments of gym.make")
    parser.add_argument(
        "--oracle",
        default=None,
        help="a saved SB3 model with Q-values (DQN, QR-DQN, this package's) that labels --env's actions "
        "(default: the bundled one, the sparse Reacher's)",
    )
    parser.add_argument(
        "--oracle-rule",
        choices=("tolerance", "greedy"),
        default="tolerance",
        help="optimal actions: within the paper's 2.5%% of the best Q-value (tolerance, default), or the greedy ones",
    )


def env_settings(args: argparse.Namespace, algorithms: tuple[str, ...] | None = None) -> tuple[tuple[str, Any], ...]:
    """``--env``/``--env-kwargs``/``--oracle`` checked for ``algorithms`` (default: ``--algorithm``), one line naming
    the option on bad input; the env kwargs."""
    from sb3_policy_shaping.experiments.runs import check_env, check_oracle_spaces, load_oracle

    try:
        env_kwargs = parse_hyperparameters(args.env_kwargs, option="--env-kwargs")
        observation_space, action_space = check_env(args.env, env_kwargs)
        registry = algorithm_registry()
        learners = [name for name in (algorithms or (args.algorithm,)) if registry[name][2]]
        if learners:  # (algorithms that learn from the oracle's labels)
            oracle = load_oracle(RunSpec(learners[0], seed=0, env_id=args.env, teacher=teacher_settings(args)))
            check_oracle_spaces(oracle, observation_space, action_space, args.env)
    except ValueError as error:
        message = str(error)
        args.parser.error("--" + message if message.startswith("oracle:") else message)  # (the option's name)
    return tuple(sorted(env_kwargs.items()))


def teacher_settings(args: argparse.Namespace) -> tuple[tuple[str, Any], ...]:
    """The teacher options ``--oracle`` and ``--oracle-rule`` give a run."""
    options: dict[str, Any] = {}
    if args.oracle is not None:
        options["oracle"] = str(args.oracle)
    if args.oracle_rule == "greedy":
        options["oracle_tolerance"] = 0.0
    return tuple(sorted(options.items()))


def command_train(args: argparse.Namespace) -> int:
    from sb3_policy_shaping.experiments.runs import train_run

    try:
        hyperparameters = parse_hyperparameters(args.hp)
    except ValueError as error:
        args.parser.error(str(error))
    check_hyperparameter_names(args.parser, list(hyperparameters), args.algorithm)
    if args.consistency is not None:
        hyperparameters["consistency"] = args.consistency
    hyperparameters.update(query_kwargs(args))
    env_kwargs = env_settings(args)
    spec = RunSpec(
        args.algorithm,
        seed=args.seed,
        steps=args.steps,
        correctness=args.correctness,
        feedback_stop=args.feedback_stop,
        hyperparameters=tuple(sorted(hyperparameters.items())),
        tensorboard_log=args.tensorboard_log,
        env_id=args.env,
        env_kwargs=env_kwargs,
        teacher=teacher_settings(args),
    )
    try:
        result = train_run(spec, keep_model=args.save is not None)
    except ValueError as error:  # a bad setting, named, before training starts
        args.parser.error(str(error))
    print(
        f"{algorithm_registry()[args.algorithm][0]} on {args.env}, P = {args.correctness}, seed {args.seed}: "
        f"cumulative reward {result.final_reward:.0f}, AUC {result.auc:.6g}, {result.wall_time:.0f} s "
        f"({args.steps / result.wall_time:.0f} steps/s)"
    )
    if result.feedback:
        feedback = result.feedback
        line = f"feedback: {feedback['labels']} labels, {feedback['queries']} queries"
        if "consistency" in feedback:
            line += ", estimated consistency " + ", ".join(f"{name} {c:.3f}" for name, c in feedback["consistency"].items())
        print(line)
    if args.save is not None:
        result.model.save(args.save)
        print(f"model saved to {args.save}")
    return 0


def protocol_from_args(args: argparse.Namespace) -> Protocol:
    settings: dict[str, Any] = dict(SCALES[args.scale])
    for name in ("steps", "feedback_stop", "best_settings", "best_runs", "average_settings", "seed"):
        value = getattr(args, name)
        if value is not None:
            settings[name] = value
    if args.correctness:
        settings["correctness"] = tuple(args.correctness)
    if args.algorithms:
        settings["algorithms"] = tuple(args.algorithms)
    if args.experiments:
        settings["experiments"] = tuple(args.experiments)
    settings["env_id"] = args.env
    settings["env_kwargs"] = env_settings(args, settings.get("algorithms", Protocol.algorithms))
    settings["teacher"] = teacher_settings(args)
    return Protocol(**settings)


def command_sweep(args: argparse.Namespace) -> int:
    from sb3_policy_shaping.experiments.report import write_report
    from sb3_policy_shaping.experiments.store import ResultStore
    from sb3_policy_shaping.experiments.sweep import check_sweep_device, run_sweep

    try:
        protocol = protocol_from_args(args)
        check_sweep_device(args.device, args.engine, args.backend)  # (before anything is written)
    except ValueError as error:
        raise SystemExit(f"sweep: {error}") from error
    store = ResultStore(args.output)
    stored = store.read_protocol()
    if stored is not None:  # (a protocol.json written before the env was part of it: the sparse Reacher's)
        stored = json.loads(json.dumps(Protocol.from_dict(stored).as_dict()))
    if stored is not None and stored != json.loads(json.dumps(protocol.as_dict())):
        raise SystemExit(
            f"--output: {args.output} holds a sweep with another protocol ({args.output}/protocol.json); "
            "give the same options to resume it, or another folder"
        )
    store.write_protocol(protocol.as_dict())
    specs = protocol.all_runs()
    if args.tensorboard_log:
        specs = [dataclasses.replace(spec, tensorboard_log=args.tensorboard_log) for spec in specs]
    print(f"{len(specs)} runs of {protocol.steps} steps ({', '.join(protocol.experiments)}) into {args.output}")
    counts = run_sweep(
        specs,
        store,
        backend=args.backend,
        workers=args.workers,
        address=args.address,
        progress=not args.quiet,
        engine=args.engine,
        batch_size=args.batch_size,
        device=args.device,
    )
    print(f"{counts['ok']} runs done, {counts['error']} crashed, {counts['skipped']} already done before")
    if not args.no_report:
        _print_report(write_report(store, protocol))
    return 1 if counts["error"] else 0


def command_report(args: argparse.Namespace) -> int:
    from sb3_policy_shaping.experiments.report import write_report
    from sb3_policy_shaping.experiments.store import ResultStore

    store = ResultStore(args.output)
    stored = store.read_protocol()
    if stored is None:
        raise SystemExit(f"--output: no sweep in {args.output} (no protocol.json)")
    protocol = Protocol.from_dict(stored)
    if args.env is not None and args.env != protocol.env_id:
        raise SystemExit(f"--env: the sweep in {args.output} is on {protocol.env_id!r}, not {args.env!r}")
    written = write_report(store, protocol, args.report_dir)
    _print_report(written)
    return 0


def _print_report(written: dict[str, Any]) -> None:
    from sb3_policy_shaping.experiments.report import to_markdown

    for name, rows in written["tables"].items():
        if name == "best_settings":
            title = "Best settings (section 4.1)"
        elif name.startswith("summary_"):
            title = f"Side by side, experiment '{name[8:]}'"
        else:
            title = f"Table 1, experiment '{name}'"
        print(f"\n{title}:\n{to_markdown(rows)}")
    missing, failed = written["missing"]["missing"], written["missing"]["failed"]
    if missing or failed:
        print(f"Incomplete: {len(missing)} runs missing, {len(failed)} crashed (run the sweep again to resume):")
        for line in (missing + failed)[:20]:
            print(f"  {line}")
    print("Written: " + ", ".join(written["files"]))


#: The algorithms a person can teach (keys of ``algorithm_registry``)
TEACHABLE = ("dps", "tamer", "ps_qrdqn")


def _human_extra() -> Any:
    try:
        from sb3_policy_shaping import human
    except ImportError as error:
        raise SystemExit(f"this command needs the human extra: pip install 'sb3-policy-shaping[human]' ({error})") from error
    return human


def _interrupt(signal_number: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signal_number}")


def command_teach(args: argparse.Namespace) -> int:
    import threading

    if threading.current_thread() is not threading.main_thread():  # (signals reach the main thread only)
        return _teach(args)
    # SIGTERM ends teaching as Ctrl-C does (the model saved, the log flushed): SDL, which pygame's renders start,
    # would otherwise take the signal for itself and the process would go on
    os.environ.setdefault("SDL_NO_SIGNAL_HANDLERS", "1")
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        return _teach(args)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _teach(args: argparse.Namespace) -> int:
    import gymnasium as gym
    import numpy as np
    from stable_baselines3.common.monitor import Monitor

    from sb3_policy_shaping.common.callbacks import FeedbackLearner
    from sb3_policy_shaping.experiments.monitoring import RewardCurveCallback

    human = _human_extra()
    registry = algorithm_registry()
    algorithm = registry[args.algorithm][1]
    if args.feedback_steps > args.steps:
        args.parser.error(f"--feedback-steps: expected at most --steps ({args.steps}), got {args.feedback_steps}")
    try:
        env = Monitor(gym.make(args.env, render_mode="rgb_array"))
    except (gym.error.Error, TypeError, ValueError) as error:
        args.parser.error(f"--env: cannot make {args.env!r} with render_mode='rgb_array': {error}")
    try:  # the page shows frames: an env that cannot draw one stops here, before a server or a model exists
        env.reset(seed=args.seed)
        frame = env.render()
    except Exception as error:
        args.parser.error(f"--env: {args.env!r} cannot render an rgb_array frame ({type(error).__name__}: {error})")
    if not isinstance(frame, np.ndarray) or frame.ndim != 3:
        args.parser.error(f"--env: {args.env!r} renders no rgb_array frame (render() gave {type(frame).__name__})")
    try:
        callback = human.HumanFeedbackCallback(
            host=args.host,
            port=args.port,
            fps=args.fps,
            feedback_stop=args.feedback_steps,
            reaction_time=args.reaction_time,
            wait_for_viewer=not args.no_wait,
            feedback_log=args.feedback_log,
            trainer=args.trainer,
            verbose=1,
            credit=args.credit,
            fit_reaction_time=args.fit_reaction_time,
            advice_others_weight=args.advice_others_weight,
            task=args.task,
            model_path=args.save,
        )
        kwargs: dict[str, Any] = dict(feedback_stop=args.feedback_steps, seed=args.seed, verbose=0)
        if args.consistency is not None:
            kwargs["consistency"] = args.consistency
        kwargs.update(query_kwargs(args))
        model = algorithm("MlpPolicy", env, **kwargs)
    except (ValueError, TypeError) as error:
        args.parser.error(str(error))  # (a bad --trainer is named: "trainer must be ...")
    assert isinstance(model, FeedbackLearner)  # (TEACHABLE holds the algorithms that learn from feedback)
    if args.port:  # a busy port is said before anything is printed (the server itself listens when training starts)
        import socket

        try:
            with socket.create_server((args.host, args.port)):
                pass
        except OSError as error:
            args.parser.error(f"--port: cannot listen on {args.host}:{args.port} ({error.strerror or error})")
    curve = RewardCurveCallback()
    print(
        f"{registry[args.algorithm][0]} on {args.env}: {args.steps} steps, "
        f"you give feedback during the first {args.feedback_steps}"
    )
    failure: BaseException | None = None
    try:
        model.learn(args.steps, callback=[callback, curve])
    except KeyboardInterrupt:
        print("Interrupted: the model is saved as it is, the labels given so far are in the log")
    except Exception as error:  # (the model trained so far and the summary are not lost)
        failure = error
    finally:
        # Saved whatever happened (also on an error), unless training never started
        if args.save is not None and model.num_timesteps > 0:
            model.save(args.save)
            print(f"Model saved to {args.save}")
    if failure is not None and model.num_timesteps == 0:  # training never ran: no summary of it
        if isinstance(failure, OSError):  # the server could not listen: a busy --port
            args.parser.error(f"--port: {failure}")
        raise failure
    labels = len(model.feedback_buffer)
    where = f", recorded in {args.feedback_log}" if args.feedback_log else ""
    print(f"{labels} labels given{where}")
    returns = np.asarray(env.get_episode_rewards(), dtype=float)
    print(f"{len(curve.rewards)} steps, {len(returns)} episodes, cumulative reward {curve.rewards.sum():.0f}")
    if len(returns):
        quarters = np.array_split(returns, min(4, len(returns)))
        print("mean episode return by quarter of training: " + ", ".join(f"{part.mean():.2f}" for part in quarters))
    if failure is not None:
        raise failure
    return 0


def command_replay_feedback(args: argparse.Namespace) -> int:
    human = _human_extra()
    try:
        log = human.FeedbackLog(args.log)
        summary = log.summary(skip_bad=True)
    except (FileNotFoundError, UnicodeDecodeError) as error:
        args.parser.error(f"log: {error}")
    replaced = f", {summary['replaced']} more given again (the last counts)" if summary["replaced"] else ""
    print(
        f"{args.log}: {summary['presses']} key presses ({summary['advice']} of them advice), {summary['labels']} labels "
        f"on {summary['credited_frames']} frames credited{replaced}"
    )
    if summary["skipped"]:
        print(f"  {summary['skipped']} bad lines skipped; the first: {summary['first_bad']}")
        if not summary["labels"]:
            return 1
    if summary["labels"]:
        first, last = summary["timesteps"]
        print(f"  time steps {first} to {last}, positive rate {summary['positive_rate']:.2f}")
        print(f"  key presses per minute: {summary['labels_per_minute']:.1f}")
        print("  trainers: " + ", ".join(f"{name} ({count})" for name, count in summary["trainers"].items()))
    reaction = summary["reaction_times"]
    if not reaction:
        print("  no reaction times (the labels have no display and key-press times)")
        return 0
    import numpy as np

    print(f"  reaction time: median {np.median(reaction):.2f} s (from display to key press)")
    histogram = args.histogram or pathlib.Path(args.log).with_suffix(".reaction_times.png")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 3.5))
    axes.hist(reaction, bins=30, color="#3b6ea5")
    axes.set_xlabel("seconds from the frame shown to the key press")
    axes.set_ylabel("labels")
    axes.set_title(f"Reaction times ({len(reaction)} labels)")
    figure.tight_layout()
    figure.savefig(histogram, dpi=100)
    plt.close(figure)
    print(f"  reaction-time histogram: {histogram}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = CommandLineParser(
        prog="sb3-policy-shaping",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="train-oracle: train the bundled oracle again (sb3-policy-shaping train-oracle --help for its options)",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    algorithms = list(algorithm_registry())

    train = commands.add_parser("train", help="one run of one algorithm (on the sparse Reacher, or any --env)")
    train.add_argument(
        "--algorithm", choices=algorithms, default="dps", help="dqn = Boltzmann DQN, dps, tamer, qrdqn, ps_qrdqn"
    )
    train.add_argument("--steps", type=integer_in(1), default=STEPS, help=f"training steps (default: {STEPS})")
    train.add_argument("--seed", type=int, default=0, help="seed of the agent and of the label noise (default: 0)")
    train.add_argument(
        "--correctness", type=number_above(0.0, inclusive=True), default=1.0, help="P, the oracle's label correctness (1.0)"
    )
    train.add_argument(
        "--consistency", type=consistency_argument, default=None, help="C for DPS, or auto: estimated (default: C = P)"
    )
    add_query_arguments(train)
    train.add_argument(
        "--feedback-stop", type=integer_in(0), default=FEEDBACK_STOP, help=f"steps with feedback (default: {FEEDBACK_STOP})"
    )
    add_env_arguments(train)
    train.add_argument("--hp", nargs="*", default=[], metavar="NAME=VALUE", help="more algorithm arguments (JSON values)")
    train.add_argument("--tensorboard-log", default=None, help="TensorBoard folder (default: none)")
    train.add_argument("--save", default=None, help="save the trained model there")
    train.set_defaults(handler=command_train, parser=train)

    sweep = commands.add_parser(
        "sweep",
        help="an experiment of the paper: random search, runs in parallel, then the report",
        description="Run the protocol of section 3.4 (resumable: run the same command again) and write its report.",
    )
    sweep.add_argument(
        "--scale", choices=list(SCALES), default="demo", help="preset counts: smoke, demo or paper (default: demo)"
    )
    sweep.add_argument("--output", type=pathlib.Path, default=pathlib.Path("runs/sweep"), help="the sweep's folder")
    sweep.add_argument("--steps", type=int, default=None, help="override: training steps per run")
    sweep.add_argument("--feedback-stop", type=int, default=None, help="override: steps with feedback")
    sweep.add_argument("--best-settings", type=int, default=None, help="override: settings of the 'best' experiment")
    sweep.add_argument("--best-runs", type=int, default=None, help="override: runs per setting of the 'best' experiment")
    sweep.add_argument("--average-settings", type=int, default=None, help="override: settings of the 'average' experiment")
    sweep.add_argument(
        "--correctness", type=float, nargs="+", default=None, help="override: values of P (default: 1.0 0.75 0.6)"
    )
    sweep.add_argument(
        "--algorithms", nargs="+", choices=algorithms, default=None, help="override: feedback algorithms (default: dps tamer)"
    )
    sweep.add_argument("--experiments", nargs="+", choices=EXPERIMENTS, default=None, help="override: best and/or average")
    sweep.add_argument("--seed", type=int, default=None, help="override: seed of the random search and first run seed")
    add_env_arguments(sweep)
    sweep.add_argument("--backend", choices=["local", "ray"], default="local", help="local processes or Ray tasks")
    sweep.add_argument(
        "--engine",
        choices=["batched", "sb3"],
        default="batched",
        help="batched (default): the runs it can train in lockstep batches (DPS, DQN-TAMER, DQN on an env as registered, "
        "without --tensorboard-log), the others through the SB3 classes; sb3: every run through the SB3 classes",
    )
    sweep.add_argument("--batch-size", type=int, default=64, help="runs per batch of the batched engine (default: 64)")
    sweep.add_argument(
        "--device", default="cpu", help="where the batched engine's networks run: cpu (default) or cuda (a GPU torch finds)"
    )
    sweep.add_argument(
        "--address",
        default=None,
        help="Ray cluster address; auto: the cluster `ray start` started on this machine (default: a local Ray "
        "instance of the sweep's own, even where a cluster runs)",
    )
    sweep.add_argument("--workers", type=int, default=None, help="local processes (default: one per core)")
    sweep.add_argument("--tensorboard-log", default=None, help="TensorBoard folder for every run (default: none)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    sweep.set_defaults(handler=command_sweep, parser=sweep)
    ranges = ", ".join(f"{name} [{low:g}, {high:g}]" for name, (low, high) in SEARCH_RANGES.items())
    sweep.epilog = f"Hyper-parameters are drawn log-uniformly: {ranges}. Scales: " + "; ".join(
        f"{name}: {values}" for name, values in SCALES.items()
    )

    report = commands.add_parser("report", help="Table 1, the best settings and Figure 3 from a sweep's results")
    report.add_argument("--output", type=pathlib.Path, default=pathlib.Path("runs/sweep"), help="the sweep's folder")
    report.add_argument("--report-dir", type=pathlib.Path, default=None, help="where to write (default: <output>/report)")
    report.add_argument("--env", default=None, help="check that the sweep is on this env (default: the sweep's own)")
    report.set_defaults(handler=command_report, parser=report)

    teach = commands.add_parser(
        "teach",
        help="you teach an agent from a web browser (the human extra)",
        description="Train an agent while you label its actions in a web page (keys: right/g = right, left/b = wrong, "
        "digits = the right action, space = pause, +/- = speed). Prints the page's address with its access token.",
    )
    teach.add_argument(
        "--env", default="DiscreteSparseReacher-v0", help="a Gymnasium env id with discrete actions that renders rgb_array"
    )
    teach.add_argument("--algorithm", choices=list(TEACHABLE), default="dps", help="dps, tamer (DQN-TAMER) or ps_qrdqn")
    teach.add_argument("--steps", type=integer_in(1), default=20_000, help="training steps (default: 20000)")
    teach.add_argument(
        "--feedback-steps", type=integer_in(1), default=3000, help="steps during which you give feedback (default: 3000)"
    )
    teach.add_argument(
        "--fps", type=number_above(0.0), default=10.0, help="steps shown per second while you teach (default: 10)"
    )
    teach.add_argument(
        "--reaction-time",
        type=number_above(0.0, inclusive=True),
        default=0.2,
        help="seconds from what you saw to your key press (0.2)",
    )
    teach.add_argument(
        "--consistency",
        type=consistency_argument,
        default=None,
        help="C: how often you think you are right (DPS; default 1), or auto: estimated from your labels",
    )
    add_query_arguments(teach)
    teach.add_argument(
        "--credit",
        choices=("point", "gamma", "uniform"),
        default="point",
        help="which frames a key press labels: point (the one shown --reaction-time before it; default), gamma "
        "(TAMER's Gamma(2, 0.28) s) or uniform ([0.2, 0.6] s), the frames weighted by the density",
    )
    teach.add_argument("--fit-reaction-time", action="store_true", help="fit your reaction time to your labels as you teach")
    teach.add_argument(
        "--advice-others-weight",
        type=number_in(0.0, 1.0),
        default=ADVICE_OTHERS_WEIGHT,
        help=f"advice (a digit) also labels each other action not optimal at this weight in [0, 1] (default: "
        f"{ADVICE_OTHERS_WEIGHT})",
    )
    teach.add_argument("--task", default=None, help="the task's goal as the page states it (default: the known task's)")
    teach.add_argument("--trainer", default="anonymous", help="your name in the recorded labels")
    teach.add_argument("--seed", type=int, default=0, help="seed of the agent (default: 0)")
    teach.add_argument("--save", default=None, help="save the trained model there")
    teach.add_argument("--feedback-log", default=None, help="record every label there (JSON lines)")
    teach.add_argument("--host", default="127.0.0.1", help="the page's address (default: 127.0.0.1, this machine only)")
    teach.add_argument("--port", type=integer_in(0, 65535), default=0, help="the page's port (default: a free one)")
    teach.add_argument("--no-wait", action="store_true", help="start training without waiting for the page")
    teach.set_defaults(handler=command_teach, parser=teach)

    replay = commands.add_parser("replay-feedback", help="the summary of a recorded teaching (a feedback log)")
    replay.add_argument("log", type=pathlib.Path, help="the feedback log (JSON lines)")
    replay.add_argument("--histogram", type=pathlib.Path, default=None, help="where to write the reaction-time histogram PNG")
    replay.set_defaults(handler=command_replay_feedback, parser=replay)

    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "OMP_NUM_THREADS" not in os.environ:
        import torch as th

        th.set_num_threads(1)  # the networks are small: more threads only wait for each other (docs: installation)
    if argv[:1] == ["train-oracle"]:  # every option (--help included) belongs to the oracle's own parser
        from sb3_policy_shaping.teachers.train_oracle import main as train_oracle_main

        return train_oracle_main(argv[1:])
    args = build_parser().parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
