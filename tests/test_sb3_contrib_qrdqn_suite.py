"""
sb3-contrib's own QR-DQN tests (of test_run, test_save_load, test_train_eval_mode, test_deterministic, test_dict_env,
test_identity, test_cnn) with ``QRDQN`` replaced by BoltzmannQRDQN and by PolicyShapingQRDQN.

sb3-contrib's tests come from the source distribution of the installed sb3-contrib version, downloaded with pip
(PyPI must be reachable: without it the test fails, it does not skip) and cached in
``.pytest_cache/d/sb3_contrib_qrdqn_suite``. ``benchmarks/sb3_contrib_qrdqn_suite.py`` describes the suite and
``benchmarks/sb3_dqn_suite.py`` runs it (see their docstrings). Both classes' runs start together (one pytest
process each, one torch thread each, as many at a time as there are CPUs), the first time either test asks.
"""

import importlib.util
import os
import sys
from pathlib import Path

import pytest

_SUITE_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "sb3_contrib_qrdqn_suite.py"


def _load_suite():
    name = _SUITE_PATH.stem
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, _SUITE_PATH)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


qrdqn_suite = _load_suite()
suite = qrdqn_suite.sb3_dqn_suite

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def results(request, tmp_path_factory) -> dict:
    root = suite.fetch_tests_or_fail(qrdqn_suite.SB3_CONTRIB_QRDQN, request, tmp_path_factory)
    jobs = min(len(qrdqn_suite.CLASS_NAMES), os.cpu_count() or 1)
    return suite.run_suites(qrdqn_suite.SB3_CONTRIB_QRDQN, root, timeout=3600, jobs=jobs)


@pytest.mark.parametrize("class_name", qrdqn_suite.CLASS_NAMES)
def test_sb3_contrib_qrdqn_tests_pass(results, class_name):
    result = results[class_name]
    problems = result.problems(qrdqn_suite.TEST_MODULES)
    if problems:
        pytest.fail(f"sb3-contrib's QR-DQN tests with QRDQN = {class_name}:\n{problems}", pytrace=False)
    print(result.summary())  # with -s or -rA: the time and the skips (sb3-contrib's own)
