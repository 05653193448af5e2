"""The teach command: an env made to render, the page's address printed, the model and the labels saved."""

import re
import socket
import threading
import urllib.parse
import urllib.request

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from sb3_policy_shaping import PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.cli import main
from sb3_policy_shaping.human import FeedbackLog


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
             "--fps", "1000", "--save", str(tmp_path / "tamer.zip")]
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


def test_teach_bad_input():
    with pytest.raises(SystemExit, match="--env"):
        main(["teach", "--env", "NoSuchEnv-v0", "--steps", "10"])
    with pytest.raises(SystemExit, match="env: the action space must be Discrete"):
        main(["teach", "--env", "Pendulum-v1", "--steps", "10", "--no-wait"])
    with pytest.raises(SystemExit, match="fps"):
        main(["teach", "--env", "CartPole-v1", "--steps", "10", "--fps", "0"])


def test_teach_refuses_a_trainer_name_the_page_cannot_use_and_a_busy_port(tmp_path):
    with pytest.raises(SystemExit, match=r"trainer must be .*-_\.@.*Dr\. O'Neil"):
        main(["teach", "--env", "CartPole-v1", "--steps", "10", "--no-wait", "--trainer", "Dr. O'Neil"])
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        log = tmp_path / "feedback.jsonl"
        with pytest.raises(SystemExit, match=f"port={port} is in use"):
            main(["teach", "--env", "CartPole-v1", "--steps", "10", "--no-wait", "--port", str(port),
                  "--feedback-log", str(log)])  # fmt: skip
    assert not log.exists()
