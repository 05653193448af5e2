"""The teach command: an env made to render, the page's address printed, the model and the labels saved."""

import json
import re
import socket
import threading
import urllib.parse
import urllib.request
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from sb3_policy_shaping import PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.cli import main
from sb3_policy_shaping.human import FeedbackLog

from .conftest import cli_error


def test_teach_without_a_page_trains_saves_and_summarises(tmp_path, capsys):
    model_path, log_path = tmp_path / "agent.zip", tmp_path / "feedback.jsonl"
    code = main(
        [
            "teach", "--env", "CartPole-v1", "--steps", "300", "--feedback-steps", "100", "--no-wait", "--fps", "1000",
            "--save", str(model_path), "--feedback-log", str(log_path), "--trainer", "dana",
        ]
    )  # fmt: skip
    assert code == 0
    out = capsys.readouterr().out
    assert re.search(r"Open http://127\.0\.0\.1:\d+/\?token=[\w-]+ in a browser", out)
    assert "0 labels given, recorded in" in out and "300 steps" in out and "mean episode return by quarter" in out
    model = PolicyShapingDQN.load(model_path)
    assert model.num_timesteps == 300 and model.feedback_stop == 100
    assert log_path.exists() and list(FeedbackLog(log_path).records()) == []


def test_teach_serves_the_page_with_its_token(tmp_path, capsys):
    """Training waits for a page at the printed address (which needs its token); a page connects, training runs."""
    result: dict[str, int] = {}

    def teach() -> None:
        result["code"] = main(
            ["teach", "--env", "CartPole-v1", "--algorithm", "tamer", "--steps", "200", "--feedback-steps", "50",
             "--fps", "1000", "--save", str(tmp_path / "tamer.zip"), "--credit", "gamma", "--fit-reaction-time",
             "--task", "Balance the pole"]
        )  # fmt: skip

    thread = threading.Thread(target=teach, daemon=True)
    thread.start()
    url = None
    for _ in range(600):
        match = re.search(r"Open (http://\S+) in a browser", capsys.readouterr().out)
        if match:
            url = match.group(1)
            break
        thread.join(0.05)
    assert url is not None, "teach printed no address"
    with urllib.request.urlopen(url, timeout=10) as response:
        assert response.status == 200 and b"<html" in response.read().lower()
    with pytest.raises(urllib.error.HTTPError, match="403"):
        urllib.request.urlopen(url.split("?")[0], timeout=10)
    thread.join(1.0)
    assert thread.is_alive() and "code" not in result, "training waits for a page"
    address = urllib.parse.urlsplit(url)
    with connect(f"ws://{address.netloc}/ws?{address.query}", origin=f"http://{address.netloc}", open_timeout=10) as page:
        hello = json.loads(page.recv(timeout=10))  # (the page is told the task, the credit and where the model goes)
        assert hello["type"] == "hello" and hello["task"] == "Balance the pole" and hello["credit"]["credit"] == "gamma"
        assert hello["directional"] is True and hello["action_names"] == ["push left", "push right"]
        assert hello["credit_window"] > 1.5  # (the density's reach, and the fit's)
        for _ in range(6000):  # a page reads what the server sends until training ends
            if not thread.is_alive():
                break
            try:
                page.recv(timeout=0.01)
            except TimeoutError:
                continue
            except ConnectionClosed:  # the server closes the page's connection when training ends
                break
    thread.join(60)
    assert result.get("code") == 0
    assert TamerDQN.load(tmp_path / "tamer.zip").num_timesteps == 200


class CannotRender(gym.Env):
    """An env that says it renders rgb_array, and cannot."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"]}
    observation_space = gym.spaces.Box(-1, 1, (2,))
    action_space = gym.spaces.Discrete(2)

    def __init__(self, render_mode=None):
        self.render_mode = render_mode

    def reset(self, seed=None, options=None):
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(2, dtype=np.float32), 0.0, False, False, {}

    def render(self):
        raise RuntimeError("no display and no offscreen context")


gym.register("CannotRender-v0", entry_point=CannotRender)


def test_teach_bad_input_is_one_line_naming_the_option(capsys):
    assert "--env: cannot make 'NoSuchEnv-v0'" in cli_error(capsys, ["teach", "--env", "NoSuchEnv-v0", "--steps", "10",
                                                                   "--feedback-steps", "5"])  # fmt: skip
    assert "env: the action space must be Discrete" in cli_error(
        capsys, ["teach", "--env", "Pendulum-v1", "--steps", "10", "--feedback-steps", "5", "--no-wait"]
    )
    assert "argument --fps: expected a number > 0, got 0" in cli_error(capsys, ["teach", "--fps", "0"])
    assert "argument --port: expected an integer in [0, 65535], got 70000" in cli_error(capsys, ["teach", "--port", "70000"])
    assert "argument --steps: expected an integer >= 1, got -5" in cli_error(capsys, ["teach", "--steps", "-5"])
    for weight in ("1.5", "-0.1", "nan", "half"):
        error = cli_error(capsys, ["teach", "--advice-others-weight", weight])
        assert "argument --advice-others-weight: expected a number in [0, 1], got" in error
    assert "--feedback-steps: expected at most --steps (100), got 3000" in cli_error(capsys, ["teach", "--steps", "100"])
    assert "--env: 'CannotRender-v0' cannot render an rgb_array frame (RuntimeError: no display" in cli_error(
        capsys, ["teach", "--env", "CannotRender-v0", "--steps", "10", "--feedback-steps", "5", "--no-wait"]
    )


def test_teach_refuses_a_trainer_name_the_page_cannot_use_and_a_busy_port(tmp_path, capsys):
    error = cli_error(capsys, ["teach", "--env", "CartPole-v1", "--steps", "10", "--feedback-steps", "5", "--no-wait",
                               "--trainer", "Dr. O'Neil"])  # fmt: skip
    assert re.search(r"trainer must be .*-_\.@.*Dr\. O'Neil", error)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        log = tmp_path / "feedback.jsonl"
        error = cli_error(capsys, ["teach", "--env", "CartPole-v1", "--steps", "10", "--feedback-steps", "5", "--no-wait",
                                   "--port", str(port), "--feedback-log", str(log)])  # fmt: skip
        assert f"--port: cannot listen on 127.0.0.1:{port}" in error  # and no summary of a training that never ran
    assert not log.exists()


def test_sigterm_ends_teaching_on_a_pygame_env_as_ctrl_c_does(tmp_path):
    """SDL (pygame's renders of CartPole) takes SIGTERM for itself unless told not to: teach must still stop, save
    the model and keep the labels."""
    import signal
    import subprocess
    import sys

    model_path = tmp_path / "agent.zip"
    process = subprocess.Popen(
        [sys.executable, "-m", "sb3_policy_shaping", "teach", "--env", "CartPole-v1", "--steps", "1000000",
         "--feedback-steps", "100", "--no-wait", "--fps", "1000", "--save", str(model_path),
         "--feedback-log", str(tmp_path / "log.jsonl")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        for line in process.stdout:
            if "feedback stopped at 100 steps" in line:  # training runs, and the env has rendered (SDL is up)
                break
        process.send_signal(signal.SIGTERM)
        output, _ = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, output
    assert "Interrupted: the model is saved" in output and model_path.exists()
    assert 100 < PolicyShapingDQN.load(model_path).num_timesteps < 1_000_000
