"""The package type-checks with mypy (configured in pyproject.toml), and so does a user's script: a typo is caught."""

import pathlib
import textwrap

from mypy import api

ROOT = pathlib.Path(__file__).resolve().parents[1]

USER_SCRIPT = """
from sb3_policy_shaping import PolicyShapingDQN, TamerDQN

model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", consistency=0.8, feedback_stop=500)
model.learn(1_000)
beta: float = model.beta
TamerDQN("MlpPolicy", "CartPole-v1", attenuation=0.9999).learn(100)
"""


def test_the_package_type_checks_and_a_misspelt_keyword_is_flagged(tmp_path):
    good = tmp_path / "good_script.py"
    good.write_text(textwrap.dedent(USER_SCRIPT))
    typo = tmp_path / "typo_script.py"
    typo.write_text(textwrap.dedent(USER_SCRIPT).replace("consistency=0.8", "consistancy=0.8"))
    stdout, stderr, status = api.run(
        [
            "--config-file",
            str(ROOT / "pyproject.toml"),
            "--cache-dir",
            str(tmp_path / "mypy_cache"),  # (the shared cache keeps the scripts' errors under an earlier run's paths)
            str(ROOT / "sb3_policy_shaping"),
            str(good),
            str(typo),
        ]
    )
    errors = [line for line in stdout.splitlines() if ": error:" in line]
    assert status == 1, stdout + stderr
    # The one error: the typo, in the user's script (none in the package, none in the correct script)
    assert len(errors) == 1, stdout
    assert errors[0].startswith(str(typo)) and 'Unexpected keyword argument "consistancy"' in errors[0], stdout
