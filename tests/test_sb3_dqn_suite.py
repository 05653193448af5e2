"""
Stable-Baselines3's own DQN tests (test_save_load, test_predict, test_deterministic, test_spaces, test_dict_env,
test_n_step_replay, test_run, test_identity) with ``DQN`` replaced by each of our DQN subclasses.

SB3's tests come from the source distribution of the installed stable-baselines3 version, downloaded with pip
(PyPI must be reachable: without it the test fails, it does not skip) and cached in ``.pytest_cache/d/sb3_dqn_suite``.
``benchmarks/sb3_dqn_suite.py`` does the work (and runs the same suite from the command line); see its docstring.
"""

import importlib.util
import sys
from pathlib import Path

import pytest

_SUITE_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "sb3_dqn_suite.py"


def _load_suite():
    name = _SUITE_PATH.stem
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, _SUITE_PATH)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


suite = _load_suite()

pytestmark = pytest.mark.slow


@pytest.fixture(scope="session")
def sb3_tests_root(request, tmp_path_factory) -> Path:
    return suite.fetch_tests_or_fail(suite.SB3_DQN, request, tmp_path_factory)


@pytest.mark.parametrize("class_name", suite.CLASS_NAMES)
def test_sb3_dqn_tests_pass(sb3_tests_root, class_name):
    result = suite.run_suite(suite.SB3_DQN, class_name, sb3_tests_root, timeout=3600)
    problems = result.problems(suite.TEST_MODULES)
    if problems:
        pytest.fail(f"SB3's DQN tests with DQN = {class_name}:\n{problems}", pytrace=False)
    print(result.summary())  # with -s or -rA: the time and the skips (SB3's own, e.g. its CUDA tests)
