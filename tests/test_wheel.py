"""The package as a wheel: it holds every module, the rl-zoo3 configs and the oracle, and the zoo runs from it."""

import os
import pathlib
import shutil
import subprocess
import sys
import textwrap
import zipfile

import pytest

from sb3_policy_shaping.zoo import ZOO_NAMES
from sb3_policy_shaping.zoo.__main__ import _config_for

ROOT = pathlib.Path(__file__).resolve().parents[1]
# Left out of the copy the wheel is built from: environments, outputs and caches
NOT_COPIED = {".git", ".venv", "build", "dist", "runs", "demo_runs", "benchmark_runs", ".pytest_cache", ".ruff_cache"}


def pip(*arguments: str, cwd: pathlib.Path) -> None:
    subprocess.run([sys.executable, "-m", "pip", *arguments], cwd=cwd, check=True, capture_output=True, text=True)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> pathlib.Path:
    """A wheel built (offline, with the environment's setuptools) from a copy of the source tree."""
    base = tmp_path_factory.mktemp("wheel")
    source = base / "source"
    source.mkdir()
    for entry in ROOT.iterdir():
        if entry.name in NOT_COPIED or entry.name.endswith(".egg-info"):
            continue
        if entry.is_dir():
            shutil.copytree(entry, source / entry.name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(entry, source / entry.name)
    pip("wheel", "--no-deps", "--no-build-isolation", "--no-index", "--wheel-dir", str(base / "dist"), str(source), cwd=base)
    (built,) = (base / "dist").glob("sb3_policy_shaping-*.whl")
    return built


def test_wheel_contents(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {path.relative_to(ROOT).as_posix() for path in (ROOT / "sb3_policy_shaping").rglob("*.py")}
    assert modules <= names, f"modules missing from the wheel (add their package to pyproject.toml): {modules - names}"
    configs = {f"sb3_policy_shaping/zoo/configs/{path.name}" for path in (ROOT / "zoo_configs").glob("*.yml")}
    assert len(configs) >= 4 and configs <= names
    oracle = {f"sb3_policy_shaping/teachers/data/{name}" for name in ("reacher_oracle.zip", "reacher_oracle.json")}
    assert oracle <= names
    static = {path.relative_to(ROOT).as_posix() for path in (ROOT / "sb3_policy_shaping" / "human" / "static").iterdir()}
    assert {f"sb3_policy_shaping/human/static/{name}" for name in ("index.html", "app.js", "style.css")} <= static <= names
    assert not any(name.startswith(("zoo_configs/", "tests/")) for name in names)


CHECK_AND_RUN = textwrap.dedent(
    """
    import pathlib, runpy, sys
    target = pathlib.Path(sys.argv[1]).resolve()
    import sb3_policy_shaping
    import sb3_policy_shaping.zoo.__main__ as zoo_main
    for module in (sb3_policy_shaping, zoo_main):
        assert pathlib.Path(module.__file__).resolve().is_relative_to(target), module.__file__
    sys.argv = ["python -m sb3_policy_shaping.zoo", *sys.argv[2:]]
    runpy.run_module("sb3_policy_shaping.zoo", run_name="__main__", alter_sys=True)
    """
)


@pytest.mark.slow
def test_zoo_trains_from_the_installed_wheel(wheel, tmp_path):
    """From an empty folder, `python -m sb3_policy_shaping.zoo train` finds the configs shipped in the wheel."""
    target, work = tmp_path / "site", tmp_path / "work"
    work.mkdir()
    pip("install", "--no-deps", "--no-index", "--target", str(target), str(wheel), cwd=tmp_path)
    assert (target / "sb3_policy_shaping" / "zoo" / "configs" / "ps_dqn.yml").is_file()
    arguments = ["train", "--algo", "ps_dqn", "--env", "DiscreteSparseReacher-v0", "-n", "200", "-f", "logs", "--seed", "0"]
    arguments += ["--eval-freq", "-1", "--log-interval", "-1", "-params", "buffer_size:1000", "learning_starts:50"]
    environment = {**os.environ, "PYTHONPATH": str(target)}  # the wheel's install first, then the environment's packages
    result = subprocess.run(
        [sys.executable, "-c", CHECK_AND_RUN, str(target), *arguments],
        cwd=work,
        env=environment,
        capture_output=True,
        text=True,
        timeout=300,
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-4000:]
    assert "FileNotFoundError" not in output
    run = work / "logs" / "ps_dqn" / "DiscreteSparseReacher-v0_1"
    assert (run / "DiscreteSparseReacher-v0.zip").is_file()
    assert len((run / "0.monitor.csv").read_text().splitlines()) >= 3  # two header lines, then the episodes
    run_arguments = (run / "DiscreteSparseReacher-v0" / "args.yml").read_text()
    assert str(target / "sb3_policy_shaping" / "zoo" / "configs" / "ps_dqn.yml") in run_arguments  # -conf given by the wrapper
    assert "reacher_oracle" in (run / "DiscreteSparseReacher-v0" / "config.yml").read_text()  # the shipped config's teacher


@pytest.mark.parametrize("algo", ZOO_NAMES)
def test_config_lookup(tmp_path, monkeypatch, algo):
    """This (editable) install finds zoo_configs/<algo>.yml from any folder; ./zoo_configs/ overrides it."""
    monkeypatch.chdir(tmp_path)
    assert pathlib.Path(_config_for(algo)).samefile(ROOT / "zoo_configs" / f"{algo}.yml")
    override = tmp_path / "zoo_configs" / f"{algo}.yml"
    override.parent.mkdir()
    override.write_text("CartPole-v1:\n  policy: 'MlpPolicy'\n")
    assert pathlib.Path(_config_for(algo)).samefile(override)
    assert _config_for("dqn") is None
