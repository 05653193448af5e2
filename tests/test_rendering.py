"""Offscreen rendering by default where there is no display."""

import os
import subprocess
import sys

import pytest

CODE = "import os, sb3_policy_shaping; print(os.environ.get('MUJOCO_GL'))"


def run(env_changes: dict[str, str | None]) -> str:
    env = dict(os.environ)
    for name, value in env_changes.items():
        if value is None:
            env.pop(name, None)
        else:
            env[name] = value
    return subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True, text=True, check=True).stdout.strip()


def test_no_display_and_no_choice_gives_an_offscreen_backend():
    assert run({"MUJOCO_GL": None, "DISPLAY": None, "WAYLAND_DISPLAY": None}) in ("egl", "osmesa")


@pytest.mark.parametrize("choice", ["egl", "osmesa", "glfw"])
def test_the_users_choice_is_kept(choice):
    assert run({"MUJOCO_GL": choice, "DISPLAY": None}) == choice


def test_with_a_display_nothing_is_chosen():
    assert run({"MUJOCO_GL": None, "DISPLAY": ":0", "WAYLAND_DISPLAY": None}) == "None"


def test_the_sparse_reacher_renders_offscreen():
    code = (
        "import gymnasium as gym, sb3_policy_shaping; e = gym.make('DiscreteSparseReacher-v0', render_mode='rgb_array');"
        "e.reset(seed=0); frame = e.render(); print(frame.shape, int(frame.std() > 1))"
    )
    env = {key: value for key, value in os.environ.items() if key not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert result.stdout.strip().endswith("(480, 480, 3) 1")
