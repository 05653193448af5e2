"""
sb3-contrib's own QR-DQN tests, run with ``QRDQN`` replaced by BoltzmannQRDQN or PolicyShapingQRDQN.

    python benchmarks/sb3_contrib_qrdqn_suite.py [--class BoltzmannQRDQN ...] [-j 2] [--cache-dir DIR] [-- PYTEST_ARGS]

``benchmarks/sb3_dqn_suite.py`` does the work, as it does for SB3's DQN tests (see its docstring); this file only
describes the suite (``SB3_CONTRIB_QRDQN``). The tests are those of the sdist of the *installed* sb3-contrib version
(it ships ``tests/``), cached in ``.pytest_cache/d/sb3_contrib_qrdqn_suite``, the folder
``tests/test_sb3_contrib_qrdqn_suite.py`` uses. ``sb3_contrib.QRDQN`` is bound to the class while the modules of
``TEST_MODULES`` are collected, and the QR-DQN tests are kept: those parametrised with the class, and those not
parametrised over algorithms whose body names ``QRDQN`` (``test_qrdqn``, ``test_qrdqn_train_with_batch_norm`` and
``test_dqn_target_update_interval``). Their modules' other tests (TQC, TRPO, ARS, CrossQ, RecurrentPPO,
MaskablePPO) are not run; nor are test_lstm.py, test_invalid_actions.py, test_distributions.py and test_utils.py,
which have no QR-DQN test.
"""

from __future__ import annotations

import sys
from pathlib import Path

if str(Path(__file__).resolve().parent) not in sys.path:  # loaded by its path (the tests do), not run as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))

import sb3_dqn_suite
from sb3_dqn_suite import Suite

SB3_CONTRIB_QRDQN = Suite(
    name="sb3_contrib_qrdqn_suite",
    distribution="sb3-contrib",
    module="sb3_contrib",
    attribute="QRDQN",
    class_names=("BoltzmannQRDQN", "PolicyShapingQRDQN"),
    test_modules=(
        "test_run.py",
        "test_save_load.py",
        "test_train_eval_mode.py",
        "test_deterministic.py",
        "test_dict_env.py",
        "test_identity.py",
        "test_cnn.py",
    ),
    selection="tests parametrised with the class, or not parametrised over algorithms and naming QRDQN in their body",
)
CLASS_NAMES = SB3_CONTRIB_QRDQN.class_names
TEST_MODULES = SB3_CONTRIB_QRDQN.test_modules


if __name__ == "__main__":
    sb3_dqn_suite.main(SB3_CONTRIB_QRDQN, __doc__)
