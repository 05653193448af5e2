"""
Stable-Baselines3's own DQN tests, run with ``DQN`` replaced by BoltzmannDQN, PolicyShapingDQN or TamerDQN.

    python benchmarks/sb3_dqn_suite.py [--class BoltzmannDQN ...] [-j JOBS] [--cache-dir DIR] [-- PYTEST_ARGS]

The tests are those of the source distribution of the *installed* stable-baselines3 version (it ships them):
``pip download --no-deps --no-binary :all: stable-baselines3==<version>``, of which ``tests/`` and ``pyproject.toml``
(SB3's pytest settings) are unpacked into the cache folder (by default ``.pytest_cache/d/sb3_dqn_suite``, the one
``tests/test_sb3_dqn_suite.py`` uses). For each class, one pytest subprocess runs the ``SB3_DQN.test_modules``
with this file as a plugin (``-p sb3_dqn_suite``), which

- binds ``stable_baselines3.DQN`` to the class while the test modules are collected, so that their
  ``from stable_baselines3 import DQN``, their parametrize lists and their ``model_class == DQN`` comparisons all
  see it (``stable_baselines3.DQN`` is SB3's DQN again once collection is over), and checks that every module's
  ``DQN`` is the class;
- keeps the DQN tests only (``SB3_DQN.selection``): the ones parametrised with the class, and the ones not parametrised
  over algorithms whose body names ``DQN``. That is SB3's ``-k DQN`` plus ``test_save_load_no_target_params``, a DQN
  test whose name does not say so;
- marks the tests of ``Suite.expected_failures`` (none for SB3's DQN tests) as strict xfails, each with its reason;
- writes a JSON report (outcome, duration and error lines of every test) for ``run_suite``.

The machinery is not DQN's: a ``Suite`` names the distribution whose sdist holds the tests, the algorithm class
rebound in its package, the package's classes put in its place, the test modules, the selection and the expected
failures. ``SB3_DQN`` is the suite above; ``benchmarks/sb3_contrib_qrdqn_suite.py`` describes sb3-contrib's QR-DQN
tests with ``QRDQN`` rebound to BoltzmannQRDQN and PolicyShapingQRDQN, and runs them with this file's functions (and
this file as the plugin: ``run_suite`` hands it the suite in an environment variable).

Nothing in the tests is changed. The tests run with one torch thread, as the project's own tests do, and import
the sb3_policy_shaping the calling process imports (its folder goes first on the subprocess's PYTHONPATH).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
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
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pytest

PLUGIN_NAME = Path(__file__).stem
REPOSITORY = Path(__file__).resolve().parents[1]
CACHE_ROOT = REPOSITORY / ".pytest_cache" / "d"  # where pytest's cache (config.cache.mkdir) keeps its folders
CLASS_VARIABLE = "SB3_DQN_SUITE_CLASS"
REPORT_VARIABLE = "SB3_DQN_SUITE_REPORT"
SUITE_VARIABLE = "SB3_DQN_SUITE_SPEC"


@dataclass(frozen=True)
class Suite:
    """The tests of a package's sdist, run with one of its algorithm classes rebound to each of ``class_names``."""

    name: str  # of the cache folder (and of the report)
    distribution: str  # the name pip downloads, e.g. "stable-baselines3"
    module: str  # the package whose attribute is rebound, e.g. "stable_baselines3"
    attribute: str  # the algorithm class rebound there, e.g. "DQN"
    class_names: tuple[str, ...]  # of sb3_policy_shaping's classes put in its place
    test_modules: tuple[str, ...]  # under tests/ of the sdist
    selection: str  # what is selected, in words (see _is_selected)
    version: str | None = None  # of the sdist; None: the installed version of ``distribution``
    # Test id, as with the package's own class (tests/test_run.py::test_x[QRDQN]) -> why it fails with every class of
    # the suite (something they deliberately do differently): run as strict xfails
    expected_failures: Mapping[str, str] = field(default_factory=dict)

    def tests_version(self) -> str:
        return self.version or importlib.metadata.version(self.distribution)

    @property
    def default_cache_dir(self) -> Path:
        return CACHE_ROOT / self.name

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> Suite:
        data = json.loads(text)
        for key in ("class_names", "test_modules"):
            data[key] = tuple(data[key])
        return cls(**data)


SB3_DQN = Suite(
    name="sb3_dqn_suite",
    distribution="stable-baselines3",
    module="stable_baselines3",
    attribute="DQN",
    class_names=("BoltzmannDQN", "PolicyShapingDQN", "TamerDQN"),
    test_modules=(
        "test_save_load.py",
        "test_predict.py",
        "test_deterministic.py",
        "test_spaces.py",
        "test_dict_env.py",
        "test_n_step_replay.py",
        "test_run.py",
        "test_identity.py",
    ),
    selection="tests parametrised with the class, or not parametrised over algorithms and naming DQN in their body",
)
CLASS_NAMES = SB3_DQN.class_names
TEST_MODULES = SB3_DQN.test_modules


class SB3TestsUnavailable(RuntimeError):
    """The tests could not be downloaded or unpacked."""


def fetch_tests(suite: Suite, cache_dir: str | os.PathLike[str], timeout: float = 600.0) -> Path:
    """
    The folder holding ``tests/`` and ``pyproject.toml`` of the sdist of ``suite.distribution`` (version
    ``suite.tests_version()``), downloaded with pip and unpacked under ``cache_dir`` the first time.

    :raises SB3TestsUnavailable: if pip cannot download it or the archive lacks a module of ``suite.test_modules``
    """
    version = suite.tests_version()
    cache_dir = Path(cache_dir)
    root = cache_dir / f"{suite.distribution}-{version}"
    if (root / ".complete").is_file():
        return root
    cache_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache_dir, prefix=".download-") as download:
        command = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", ":all:"]
        command += ["--disable-pip-version-check", "--no-input", "--timeout", "60", "-d", download]
        command.append(f"{suite.distribution}=={version}")
        try:
            process = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as error:
            raise SB3TestsUnavailable(f"`{' '.join(command)}` took more than {timeout:.0f} s") from error
        names = sorted({suite.distribution, suite.distribution.replace("-", "_")})  # an sdist is named either way
        archives = [path for name in names for path in sorted(Path(download).glob(f"{name}-*.tar.gz"))]
        if process.returncode != 0 or not archives:
            raise SB3TestsUnavailable(
                f"`{' '.join(command)}` failed (exit status {process.returncode}, archives: {archives}):\n"
                + "\n".join((process.stdout + process.stderr).strip().splitlines()[-25:])
            )
        unpacked = Path(tempfile.mkdtemp(dir=cache_dir, prefix=".unpack-"))
        try:
            _unpack_tests(archives[0], unpacked)
            missing = [name for name in suite.test_modules if not (unpacked / "tests" / name).is_file()]
            if missing:
                raise SB3TestsUnavailable(f"{archives[0].name} has no tests/{', tests/'.join(missing)}")
            (unpacked / ".complete").write_text(f"{archives[0].name}\n")
            if root.exists():  # an incomplete earlier attempt
                shutil.rmtree(root)
            unpacked.rename(root)
        finally:
            shutil.rmtree(unpacked, ignore_errors=True)
    return root


def fetch_tests_or_fail(suite: Suite, request, tmp_path_factory) -> Path:
    """``fetch_tests`` for a pytest fixture: into pytest's cache (``<suite.name>`` folder), or a temporary folder with
    ``-p no:cacheprovider``; a test failure (not a skip) if the tests cannot be had."""
    cache = getattr(request.config, "cache", None)
    cache_dir = cache.mkdir(suite.name) if cache is not None else tmp_path_factory.mktemp(suite.name)
    try:
        return fetch_tests(suite, cache_dir)
    except SB3TestsUnavailable as error:
        pytest.fail(
            f"could not get the tests of {suite.distribution} {suite.tests_version()} from PyPI: {error}", pytrace=False
        )


def _unpack_tests(archive: Path, destination: Path) -> None:
    """Unpack ``<top>/tests/**`` and ``<top>/pyproject.toml`` of an sdist (not its package: it must not shadow the
    installed one)."""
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
    test_line: str  # the line of the test file the error went through, if any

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
    tests: str = "SB3 DQN tests"  # which, in words
    selected: list[str] = field(default_factory=list)
    passed: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    xfailed: list[tuple[str, str, SuiteFailure]] = field(default_factory=list)  # (test id, reason, failure)
    failures: list[SuiteFailure] = field(default_factory=list)
    collection_errors: list[str] = field(default_factory=list)
    durations: dict[str, float] = field(default_factory=dict)
    output: str = ""

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and not self.failures and not self.collection_errors and bool(self.selected)

    def summary(self) -> str:
        lines = [
            f"{self.class_name}: {len(self.selected)} {self.tests}, {len(self.passed)} passed, {len(self.failures)}"
            f" failed, {len(self.xfailed)} failed as expected, {len(self.skipped)} skipped, in {self.duration:.0f} s"
            f" (pytest exit status {self.returncode}; {self.package or 'sb3_policy_shaping not imported'})"
        ]
        lines += [f"  COLLECTION ERROR {error}" for error in self.collection_errors]
        lines += [f"  FAILED {failure}" for failure in self.failures]
        lines += [f"  failed as expected ({reason}): {failure}" for _, reason, failure in self.xfailed]
        lines += [f"  skipped {nodeid}: {reason}" for nodeid, reason in self.skipped]
        return "\n".join(lines)

    def problems(self, test_modules: tuple[str, ...] | list[str]) -> str:
        """Empty if the run is ok and selected tests in each of ``test_modules``; else what went wrong (with the end
        of pytest's output where the report alone does not tell)."""
        without_tests = [name for name in test_modules if not any(t.startswith(f"tests/{name}::") for t in self.selected)]
        if self.ok and not without_tests:
            return ""
        details = self.summary()
        if without_tests:
            details += f"\n  no test selected in {', '.join(without_tests)}"
        if not self.failures or self.collection_errors or self.returncode not in (0, 1):
            details += "\n\npytest's output (end):\n" + "\n".join(self.output.strip().splitlines()[-60:])
        return details


def _package_location() -> Path:
    """The folder from which this process imports sb3_policy_shaping."""
    spec = importlib.util.find_spec("sb3_policy_shaping")
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError("sb3_policy_shaping is not importable")
    return Path(spec.origin).resolve().parents[1]


def run_suite(
    suite: Suite,
    class_name: str,
    tests_root: str | os.PathLike[str],
    pytest_args: tuple[str, ...] | list[str] = (),
    timeout: float | None = None,
) -> SuiteResult:
    """Run the tests of ``suite`` in ``tests_root`` (from ``fetch_tests``) with ``suite.attribute`` rebound to
    ``class_name``."""
    if class_name not in suite.class_names:
        raise ValueError(f"class_name must be one of {suite.class_names}, got {class_name!r}")
    root = Path(tests_root)
    with tempfile.TemporaryDirectory(prefix=f"{suite.name}-") as scratch:
        report_path = Path(scratch) / "report.json"
        command = [sys.executable, "-m", "pytest", "-p", PLUGIN_NAME, "-p", "no:cacheprovider"]
        command += ["-c", str(root / "pyproject.toml"), "--rootdir", str(root), "-q", "-rfEsx", "--durations=10"]
        command += [str(root / "tests" / name) for name in suite.test_modules]
        command += list(pytest_args)
        # This plugin, and the sb3_policy_shaping this process would import (not another installed copy)
        python_path = [str(Path(__file__).resolve().parent), str(_package_location())]
        python_path += [path for path in [os.environ.get("PYTHONPATH")] if path]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(python_path))
        env[SUITE_VARIABLE] = suite.to_json()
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
    tests = f"{suite.distribution} {suite.tests_version()} {suite.attribute} tests"
    result = SuiteResult(class_name, returncode, duration, tests=tests, output=output)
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
            failure = SuiteFailure(**{key: test[key] for key in SuiteFailure.__dataclass_fields__})
            if test["outcome"] == "xfailed":
                result.xfailed.append((test["nodeid"], test["reason"], failure))
            else:
                result.failures.append(failure)
    if not report:
        result.collection_errors.append("no report from the plugin: the pytest run did not get to its end")
    return result


def run_suites(
    suite: Suite,
    tests_root: str | os.PathLike[str],
    class_names: tuple[str, ...] | list[str] | None = None,
    pytest_args: tuple[str, ...] | list[str] = (),
    timeout: float | None = None,
    jobs: int = 1,
) -> dict[str, SuiteResult]:
    """``run_suite`` for each of ``class_names`` (by default the suite's), ``jobs`` pytest processes at a time (each
    runs one torch thread)."""
    from concurrent.futures import ThreadPoolExecutor

    names = list(class_names or suite.class_names)
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        results = pool.map(lambda name: run_suite(suite, name, tests_root, pytest_args, timeout), names)
        return dict(zip(names, results, strict=True))


# --------------------------------------------------------------------------------------------------------------------
# The pytest plugin (active in the subprocesses of run_suite only, where it is loaded with ``-p sb3_dqn_suite``)

_state: dict[str, Any] = {}


def _suite_and_class() -> tuple[Suite, type]:
    import sb3_policy_shaping

    spec = os.environ.get(SUITE_VARIABLE)
    suite = Suite.from_json(spec) if spec else SB3_DQN
    name = os.environ.get(CLASS_VARIABLE, "")
    if name not in suite.class_names:
        raise pytest.UsageError(f"{PLUGIN_NAME}: set {CLASS_VARIABLE} to one of {suite.class_names}, not {name!r}")
    return suite, getattr(sb3_policy_shaping, name)


def pytest_configure(config) -> None:
    import torch as th

    suite, target = _suite_and_class()
    package = str(Path(sys.modules[target.__module__.split(".")[0]].__file__).parent)
    _state.update(suite=suite, target=target, package=package, rootpath=config.rootpath.resolve())
    _state.update(tests=[], collection_errors=[], selected=[], durations={})
    module = importlib.import_module(suite.module)
    if module.__version__ != importlib.metadata.version(suite.distribution):
        raise RuntimeError(f"{suite.module} {module.__version__} imported from {module.__file__}")
    th.set_num_threads(1)


@pytest.hookimpl(wrapper=True)
def pytest_collection(session):
    """Collect (import) the test modules with the suite's attribute (``stable_baselines3.DQN``...) bound to the
    class."""
    suite = _state["suite"]
    module = importlib.import_module(suite.module)
    original = getattr(module, suite.attribute)
    setattr(module, suite.attribute, _state["target"])
    try:
        return (yield)
    finally:
        setattr(module, suite.attribute, original)


def _names(code: types.CodeType) -> set[str]:
    """The global and attribute names a function's code (nested functions and lambdas included) refers to."""
    names = set(code.co_names)
    for constant in code.co_consts:
        if isinstance(constant, types.CodeType):
            names |= _names(constant)
    return names


def _algorithm_arguments(item) -> set[str]:
    """The arguments of the test's parametrize marks that list an algorithm class among their values (its other
    values, such as test_deterministic.py's ``ARS_MULTI = "ars_multi"`` of sb3-contrib, stand for algorithms too)."""
    from stable_baselines3.common.base_class import BaseAlgorithm

    arguments: set[str] = set()
    for mark in item.iter_markers(name="parametrize"):
        argnames = mark.kwargs.get("argnames", mark.args[0] if mark.args else ())
        argvalues = mark.kwargs.get("argvalues", mark.args[1] if len(mark.args) > 1 else ())
        if isinstance(argnames, str):
            argnames = [name.strip() for name in argnames.split(",") if name.strip()]
        values = []
        for value in argvalues:
            if hasattr(value, "values") and hasattr(value, "marks"):  # pytest.param(...)
                values += list(value.values)
            else:
                values += list(value) if len(argnames) > 1 else [value]
        if any(isinstance(value, type) and issubclass(value, BaseAlgorithm) for value in values):
            arguments |= set(argnames)
    return arguments


def _is_selected(item, target: type, attribute: str) -> bool:
    """Parametrised over algorithms: with ``target``; else: the test's body names ``attribute``."""
    params = getattr(getattr(item, "callspec", None), "params", {})
    algorithm_arguments = _algorithm_arguments(item) & set(params)
    if algorithm_arguments:
        return any(params[name] is target for name in algorithm_arguments)
    function = getattr(item, "function", None)
    return function is not None and attribute in _names(function.__code__)


@pytest.hookimpl(tryfirst=True)  # before -k and -m, which may narrow the selection further
def pytest_collection_modifyitems(session, config, items) -> None:
    suite, target = _state["suite"], _state["target"]
    tests_dir = config.rootpath / "tests"
    for name in suite.test_modules:  # imported by the collection, when the suite's attribute was the class
        module = sys.modules.get(Path(name).stem)
        if module is None or Path(module.__file__).resolve() != (tests_dir / name).resolve():
            _usage_error(f"{tests_dir / name} was not collected (got {module})")
        if getattr(module, suite.attribute, None) is not target:
            _usage_error(f"{suite.attribute} of {name} is {getattr(module, suite.attribute, None)}, not {target}")
    selected = [item for item in items if _is_selected(item, target, suite.attribute)]
    deselected = [item for item in items if not _is_selected(item, target, suite.attribute)]
    # The ids with the original class's name (the parametrize ids of the class are its __name__)
    generic_ids = {item.nodeid.replace(target.__name__, suite.attribute): item for item in selected}
    unknown = sorted(set(suite.expected_failures) - set(generic_ids))
    if unknown:
        _usage_error(f"expected failures that are no selected test: {', '.join(unknown)}")
    for nodeid, reason in suite.expected_failures.items():
        generic_ids[nodeid].add_marker(pytest.mark.xfail(reason=reason, strict=True))
    items[:] = selected
    if deselected:
        config.hook.pytest_deselected(items=deselected)
    _state["selection_done"] = True


def _usage_error(message: str) -> None:
    _state["collection_errors"].append(message)
    raise pytest.UsageError(f"{PLUGIN_NAME}: {message}")


def pytest_collection_finish(session) -> None:
    if _state.get("selection_done"):  # (pytest calls this hook after a failed pytest_collection_modifyitems too)
        _state["selected"] = [item.nodeid for item in session.items]


def pytest_collectreport(report) -> None:
    if report.failed:
        _state["collection_errors"].append(f"{report.nodeid}: {_crash(report)[0]}")


def _crash(report) -> tuple[str, str, str]:
    """The exception message, its location and the line of a test file the traceback went through."""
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
    """A path inside the unpacked sdist, relative to it (as in the test ids)."""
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
        xfailed = report.skipped and hasattr(report, "wasxfail")
        _state["tests"].append(
            dict(
                nodeid=report.nodeid,
                when=report.when,
                outcome="xfailed" if xfailed else report.outcome,
                reason=report.wasxfail if xfailed else "",
                message=message,
                location=location,
                test_line=test_line,
            )
        )


def pytest_sessionfinish(session, exitstatus) -> None:
    path = os.environ.get(REPORT_VARIABLE)
    if path and _state:
        report = {key: _state[key] for key in ("package", "selected", "collection_errors", "tests", "durations")}
        report["suite"] = _state["suite"].name
        report["exitstatus"] = int(exitstatus)
        Path(path).write_text(json.dumps(report, indent=1))


# --------------------------------------------------------------------------------------------------------------------


def main(suite: Suite = SB3_DQN, description: str | None = None) -> None:
    parser = argparse.ArgumentParser(description=description or __doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--class", dest="classes", action="append", choices=suite.class_names, help="default: all")
    parser.add_argument("--cache-dir", type=Path, default=suite.default_cache_dir, help="default: %(default)s")
    parser.add_argument("-j", "--jobs", type=int, default=1, help="pytest processes at a time (default: 1)")
    parser.add_argument("-v", "--verbose", action="store_true", help="print pytest's output too")
    parser.add_argument("pytest_args", nargs="*", help="more pytest arguments (after --), e.g. -- -k test_predict")
    args = parser.parse_args()
    root = fetch_tests(suite, args.cache_dir)
    print(f"{suite.distribution} {suite.tests_version()} tests from {root}", flush=True)
    results = run_suites(suite, root, args.classes, args.pytest_args, jobs=args.jobs)
    for result in results.values():
        if args.verbose:
            print(result.output)
        print(result.summary(), flush=True)
    print("\n" + "\n".join(f"{r.class_name}: {'ok' if r.ok else 'FAILED'} in {r.duration:.0f} s" for r in results.values()))
    sys.exit(0 if all(result.ok for result in results.values()) else 1)


if __name__ == "__main__":
    main()
