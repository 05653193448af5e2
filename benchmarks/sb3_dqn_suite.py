"""
Stable-Baselines3's own DQN tests, run with ``DQN`` replaced by BoltzmannDQN, PolicyShapingDQN or TamerDQN.

    python benchmarks/sb3_dqn_suite.py [--class BoltzmannDQN ...] [--cache-dir DIR] [-- PYTEST_ARGS]

The tests are those of the source distribution of the *installed* stable-baselines3 version (it ships them):
``pip download --no-deps --no-binary :all: stable-baselines3==<version>``, of which ``tests/`` and ``pyproject.toml``
(SB3's pytest settings) are unpacked into the cache folder (by default ``.pytest_cache/d/sb3_dqn_suite``, the one
``tests/test_sb3_dqn_suite.py`` uses). For each class, one pytest subprocess runs the modules of ``TEST_MODULES``
with this file as a plugin (``-p sb3_dqn_suite``), which

- binds ``stable_baselines3.DQN`` to the class while the test modules are collected, so that their
  ``from stable_baselines3 import DQN``, their parametrize lists and their ``model_class == DQN`` comparisons all
  see it (``stable_baselines3.DQN`` is SB3's DQN again once collection is over), and checks that every module's
  ``DQN`` is the class;
- keeps the DQN tests only (``DQN_SELECTION``): the ones parametrised with the class, and the ones not parametrised
  over algorithms whose body names ``DQN``. That is SB3's ``-k DQN`` plus ``test_save_load_no_target_params``, a DQN
  test whose name does not say so;
- writes a JSON report (outcome, duration and error lines of every test) for ``run_suite``.

Nothing in SB3's tests is changed. The tests run with one torch thread, as the project's own tests do, and import
the sb3_policy_shaping the calling process imports (its folder goes first on the subprocess's PYTHONPATH).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

CLASS_NAMES = ("BoltzmannDQN", "PolicyShapingDQN", "TamerDQN")
TEST_MODULES = (
    "test_save_load.py",
    "test_predict.py",
    "test_deterministic.py",
    "test_spaces.py",
    "test_dict_env.py",
    "test_n_step_replay.py",
    "test_run.py",
    "test_identity.py",
)
DQN_SELECTION = "tests parametrised with the class, or not parametrised over algorithms and naming DQN in their body"
CLASS_VARIABLE = "SB3_DQN_SUITE_CLASS"
REPORT_VARIABLE = "SB3_DQN_SUITE_REPORT"
PLUGIN_NAME = Path(__file__).stem
REPOSITORY = Path(__file__).resolve().parents[1]
DEFAULT_CACHE_DIR = REPOSITORY / ".pytest_cache" / "d" / "sb3_dqn_suite"


class SB3TestsUnavailable(RuntimeError):
    """SB3's tests could not be downloaded or unpacked."""


def installed_sb3_version() -> str:
    return importlib.metadata.version("stable-baselines3")


def fetch_sb3_tests(cache_dir: str | os.PathLike[str], version: str | None = None, timeout: float = 600.0) -> Path:
    """
    The folder holding ``tests/`` and ``pyproject.toml`` of the stable-baselines3 sdist of ``version`` (by default the
    installed one), downloaded with pip and unpacked under ``cache_dir`` the first time.

    :raises SB3TestsUnavailable: if pip cannot download it or the archive lacks a module of ``TEST_MODULES``
    """
    version = version or installed_sb3_version()
    cache_dir = Path(cache_dir)
    root = cache_dir / f"stable-baselines3-{version}"
    if (root / ".complete").is_file():
        return root
    cache_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache_dir, prefix=".download-") as download:
        command = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", ":all:"]
        command += ["--disable-pip-version-check", "--no-input", "--timeout", "60", "-d", download]
        command.append(f"stable-baselines3=={version}")
        try:
            process = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as error:
            raise SB3TestsUnavailable(f"`{' '.join(command)}` took more than {timeout:.0f} s") from error
        archives = sorted(Path(download).glob("stable_baselines3-*.tar.gz")) + sorted(
            Path(download).glob("stable-baselines3-*.tar.gz")
        )
        if process.returncode != 0 or not archives:
            raise SB3TestsUnavailable(
                f"`{' '.join(command)}` failed (exit status {process.returncode}, archives: {archives}):\n"
                + "\n".join((process.stdout + process.stderr).strip().splitlines()[-25:])
            )
        unpacked = Path(tempfile.mkdtemp(dir=cache_dir, prefix=".unpack-"))
        try:
            _unpack_tests(archives[0], unpacked)
            missing = [name for name in TEST_MODULES if not (unpacked / "tests" / name).is_file()]
            if missing:
                raise SB3TestsUnavailable(f"{archives[0].name} has no tests/{', tests/'.join(missing)}")
            (unpacked / ".complete").write_text(f"{archives[0].name}\n")
            if root.exists():  # an incomplete earlier attempt
                shutil.rmtree(root)
            unpacked.rename(root)
        finally:
            shutil.rmtree(unpacked, ignore_errors=True)
    return root


def _unpack_tests(archive: Path, destination: Path) -> None:
    """Unpack ``<top>/tests/**`` and ``<top>/pyproject.toml`` of an sdist (not its package: it must not shadow the
    installed stable_baselines3)."""
    with tarfile.open(archive) as tar:
        members = []
        for member in tar.getmembers():
            parts = Path(member.name).parts
            if len(parts) < 2 or not (member.isfile() or member.isdir()):
                continue
            inner = Path(*parts[1:])
            if ".." in inner.parts or inner.is_absolute():
                raise SB3TestsUnavailable(f"{archive.name}: unexpected member {member.name!r}")
            if inner.parts[0] == "tests" or inner == Path("pyproject.toml"):
                member.name = str(inner)
                members.append(member)
        # filter="data" where this Python has it (3.10.12+, 3.11.4+): the members are plain files and folders anyway
        tar.extractall(destination, members=members, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))


@dataclass
class SuiteFailure:
    nodeid: str
    when: str  # setup, call or teardown
    message: str  # the exception line(s) of the crash
    location: str  # path:line of the crash
    test_line: str  # the line of the SB3 test file the error went through, if any

    def __str__(self) -> str:
        where = f" [{self.when}]" if self.when != "call" else ""
        test_line = f" (from {self.test_line})" if self.test_line and self.test_line != self.location else ""
        return f"{self.nodeid}{where}: {self.message}\n    at {self.location}{test_line}"


@dataclass
class SuiteResult:
    class_name: str
    returncode: int
    duration: float
    package: str = ""  # the sb3_policy_shaping folder the classes came from
    selected: list[str] = field(default_factory=list)
    passed: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    failures: list[SuiteFailure] = field(default_factory=list)
    collection_errors: list[str] = field(default_factory=list)
    durations: dict[str, float] = field(default_factory=dict)
    output: str = ""

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and not self.failures and not self.collection_errors and bool(self.selected)

    def summary(self) -> str:
        lines = [
            f"{self.class_name}: {len(self.selected)} SB3 DQN tests, {len(self.passed)} passed, {len(self.failures)} failed,"
            f" {len(self.skipped)} skipped, in {self.duration:.0f} s (pytest exit status {self.returncode};"
            f" {self.package or 'sb3_policy_shaping not imported'})"
        ]
        lines += [f"  COLLECTION ERROR {error}" for error in self.collection_errors]
        lines += [f"  FAILED {failure}" for failure in self.failures]
        lines += [f"  skipped {nodeid}: {reason}" for nodeid, reason in self.skipped]
        return "\n".join(lines)


def _package_location() -> Path:
    """The folder from which this process imports sb3_policy_shaping."""
    spec = importlib.util.find_spec("sb3_policy_shaping")
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError("sb3_policy_shaping is not importable")
    return Path(spec.origin).resolve().parents[1]


def run_suite(
    class_name: str,
    sb3_root: str | os.PathLike[str],
    pytest_args: tuple[str, ...] | list[str] = (),
    timeout: float | None = None,
) -> SuiteResult:
    """Run SB3's DQN tests of ``sb3_root`` (from ``fetch_sb3_tests``) with ``DQN`` rebound to ``class_name``."""
    if class_name not in CLASS_NAMES:
        raise ValueError(f"class_name must be one of {CLASS_NAMES}, got {class_name!r}")
    root = Path(sb3_root)
    with tempfile.TemporaryDirectory(prefix="sb3_dqn_suite-") as scratch:
        report_path = Path(scratch) / "report.json"
        command = [sys.executable, "-m", "pytest", "-p", PLUGIN_NAME, "-p", "no:cacheprovider"]
        command += ["-c", str(root / "pyproject.toml"), "--rootdir", str(root), "-q", "-rfEs", "--durations=10"]
        command += [str(root / "tests" / name) for name in TEST_MODULES]
        command += list(pytest_args)
        # This plugin, and the sb3_policy_shaping this process would import (not another installed copy)
        python_path = [str(Path(__file__).resolve().parent), str(_package_location())]
        python_path += [path for path in [os.environ.get("PYTHONPATH")] if path]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(python_path))
        env[CLASS_VARIABLE] = class_name
        env[REPORT_VARIABLE] = str(report_path)
        start = time.perf_counter()
        try:
            process = subprocess.run(command, cwd=root, env=env, capture_output=True, text=True, timeout=timeout)
            returncode, output = process.returncode, process.stdout + process.stderr
        except subprocess.TimeoutExpired as error:
            returncode = -1
            output = f"{error.stdout or ''}{error.stderr or ''}\nTIMEOUT: the pytest run took more than {timeout} s"
        duration = time.perf_counter() - start
        report = json.loads(report_path.read_text()) if report_path.is_file() else {}
    result = SuiteResult(class_name, returncode, duration, output=output)
    result.package = report.get("package", "")
    result.selected = report.get("selected", [])
    result.collection_errors = report.get("collection_errors", [])
    result.durations = report.get("durations", {})
    for test in report.get("tests", []):
        if test["outcome"] == "passed":
            result.passed.append(test["nodeid"])
        elif test["outcome"] == "skipped":
            result.skipped.append((test["nodeid"], test["message"]))
        else:
            result.failures.append(SuiteFailure(**{key: test[key] for key in SuiteFailure.__dataclass_fields__}))
    if not report:
        result.collection_errors.append("no report from the plugin: the pytest run did not get to its end")
    return result


# --------------------------------------------------------------------------------------------------------------------
# The pytest plugin (active in the subprocesses of run_suite only, where it is loaded with ``-p sb3_dqn_suite``)

_state: dict[str, Any] = {}


def _target_class() -> type:
    import sb3_policy_shaping

    name = os.environ.get(CLASS_VARIABLE, "")
    if name not in CLASS_NAMES:
        raise pytest.UsageError(f"{PLUGIN_NAME}: set {CLASS_VARIABLE} to one of {CLASS_NAMES}, not {name!r}")
    return getattr(sb3_policy_shaping, name)


def pytest_configure(config) -> None:
    import stable_baselines3
    import torch as th

    target = _target_class()
    package = str(Path(sys.modules[target.__module__.split(".")[0]].__file__).parent)
    _state.update(target=target, package=package, rootpath=config.rootpath.resolve())
    _state.update(tests=[], collection_errors=[], selected=[], durations={})
    if stable_baselines3.__version__ != installed_sb3_version():
        raise RuntimeError(f"stable_baselines3 {stable_baselines3.__version__} imported from {stable_baselines3.__file__}")
    th.set_num_threads(1)


@pytest.hookimpl(wrapper=True)
def pytest_collection(session):
    """Collect (import) the test modules with ``stable_baselines3.DQN`` bound to the class."""
    import stable_baselines3

    original = stable_baselines3.DQN
    stable_baselines3.DQN = _state["target"]
    try:
        return (yield)
    finally:
        stable_baselines3.DQN = original


def _names(code: types.CodeType) -> set[str]:
    """The global and attribute names a function's code (nested functions and lambdas included) refers to."""
    names = set(code.co_names)
    for constant in code.co_consts:
        if isinstance(constant, types.CodeType):
            names |= _names(constant)
    return names


def _is_dqn_test(item, target: type) -> bool:
    from stable_baselines3.common.base_class import BaseAlgorithm

    params = getattr(getattr(item, "callspec", None), "params", {})
    algorithms = [value for value in params.values() if isinstance(value, type) and issubclass(value, BaseAlgorithm)]
    if algorithms:
        return target in algorithms
    function = getattr(item, "function", None)
    return function is not None and "DQN" in _names(function.__code__)


@pytest.hookimpl(trylast=True)  # after -k and -m
def pytest_collection_modifyitems(session, config, items) -> None:
    target = _state["target"]
    tests_dir = config.rootpath / "tests"
    for name in TEST_MODULES:  # imported by the collection, when stable_baselines3.DQN was the class
        module = sys.modules.get(Path(name).stem)
        if module is None or Path(module.__file__).resolve() != (tests_dir / name).resolve():
            raise pytest.UsageError(f"{PLUGIN_NAME}: SB3's {tests_dir / name} was not collected (got {module})")
        if getattr(module, "DQN", None) is not target:
            raise pytest.UsageError(f"{PLUGIN_NAME}: DQN of {name} is {getattr(module, 'DQN', None)}, not {target}")
    selected = [item for item in items if _is_dqn_test(item, target)]
    deselected = [item for item in items if not _is_dqn_test(item, target)]
    items[:] = selected
    if deselected:
        config.hook.pytest_deselected(items=deselected)
    _state["selected"] = [item.nodeid for item in selected]


def pytest_collectreport(report) -> None:
    if report.failed:
        _state["collection_errors"].append(f"{report.nodeid}: {_crash(report)[0]}")


def _crash(report) -> tuple[str, str, str]:
    """The exception message, its location and the SB3 test line the traceback went through."""
    longrepr = report.longrepr
    if isinstance(longrepr, tuple):  # skips: (path, line, reason)
        return str(longrepr[2]), f"{longrepr[0]}:{longrepr[1]}", ""
    crash = getattr(longrepr, "reprcrash", None)
    if crash is None:
        return "\n".join(str(longrepr).strip().splitlines()[-5:]), "", ""
    message = "\n    ".join(crash.message.strip().splitlines()[:6])
    for _, earlier, description in getattr(longrepr, "chain", [])[:-1]:  # chained exceptions, outermost last
        if earlier is not None:
            link = "caused by" if description and "direct cause" in description else "raised while handling"
            message += f"\n    {link} {_relative(earlier.path)}:{earlier.lineno}: "
            message += " ".join(earlier.message.strip().splitlines()[:3])
    test_line = ""
    for entry in getattr(getattr(longrepr, "reprtraceback", None), "reprentries", []):
        location = getattr(entry, "reprfileloc", None)
        if location is not None and f"{os.sep}tests{os.sep}test_" in f"{os.sep}{location.path}":
            test_line = f"{_relative(location.path)}:{location.lineno}"
    return message, f"{_relative(crash.path)}:{crash.lineno}", test_line


def _relative(path: str) -> str:
    """A path inside SB3's unpacked sdist, relative to it (as in the test ids)."""
    root = _state.get("rootpath")
    with contextlib.suppress(ValueError, TypeError):
        return str(Path(path).resolve().relative_to(root))
    return str(path)


def pytest_runtest_logreport(report) -> None:
    _state["durations"][report.nodeid] = _state["durations"].get(report.nodeid, 0.0) + report.duration
    if report.when == "call" or report.outcome != "passed":
        message, location, test_line = ("", "", "") if report.passed else _crash(report)
        if report.when == "teardown" and report.passed:
            return
        _state["tests"].append(
            dict(
                nodeid=report.nodeid,
                when=report.when,
                outcome=report.outcome,
                message=message,
                location=location,
                test_line=test_line,
            )
        )


def pytest_sessionfinish(session, exitstatus) -> None:
    path = os.environ.get(REPORT_VARIABLE)
    if path and _state:
        report = {key: _state[key] for key in ("package", "selected", "collection_errors", "tests", "durations")}
        report["exitstatus"] = int(exitstatus)
        Path(path).write_text(json.dumps(report, indent=1))


# --------------------------------------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--class", dest="classes", action="append", choices=CLASS_NAMES, help="default: all three")
    parser.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE_DIR, help=f"default: {DEFAULT_CACHE_DIR}")
    parser.add_argument("-v", "--verbose", action="store_true", help="print pytest's output too")
    parser.add_argument("pytest_args", nargs="*", help="more pytest arguments (after --), e.g. -- -k test_predict")
    args = parser.parse_args()
    root = fetch_sb3_tests(args.cache_dir)
    print(f"SB3 {installed_sb3_version()} tests from {root}")
    results = []
    for class_name in args.classes or CLASS_NAMES:
        result = run_suite(class_name, root, args.pytest_args)
        if args.verbose:
            print(result.output)
        print(result.summary(), flush=True)
        results.append(result)
    print("\n" + "\n".join(f"{r.class_name}: {'ok' if r.ok else 'FAILED'} in {r.duration:.0f} s" for r in results))
    sys.exit(0 if all(result.ok for result in results) else 1)


if __name__ == "__main__":
    main()
