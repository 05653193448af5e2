"""The web server of HumanFeedbackCallback without a browser: the token, the Origin, the messages, the rate limit,
and the callback's life (a server per learn(), stopped when it ends or fails)."""

import base64
import contextlib
import json
import os
import socket
import threading
import time
import urllib.error
import urllib.request
import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from sb3_policy_shaping import SPARSE_REACHER_ID, PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.common.callbacks import FeedbackTrainingCallback, find_callback
from sb3_policy_shaping.human import FeedbackLog, FeedbackServer, HumanFeedbackCallback, MessageError, parse_message
from sb3_policy_shaping.human.server import (
    CLOSE_TIMEOUT,
    FLUSH_TIMEOUT,
    FRAME,
    MAX_MESSAGE_BYTES,
    MAX_PRESS_FRAMES,
    RateLimiter,
    _Connection,
    action_labels,
)
from sb3_policy_shaping.human.tasks import KNOWN_TASKS

os.environ.setdefault("MUJOCO_GL", "egl")

SERVER_THREAD = "sb3-policy-shaping-feedback-server"


def server_threads() -> list[threading.Thread]:
    return [thread for thread in threading.enumerate() if thread.name == SERVER_THREAD]


def port_is_closed(port: int) -> bool:
    with socket.socket() as probe:
        probe.settimeout(1.0)
        return probe.connect_ex(("127.0.0.1", port)) != 0


def http_get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as error:
        return error.code, error.read()


def ws_url(server: FeedbackServer, token: str | None = None) -> str:
    return f"ws://127.0.0.1:{server.port}/ws?token={server.token if token is None else token}"


def origin(server: FeedbackServer) -> str:
    return f"http://127.0.0.1:{server.port}"


def receive(websocket, message_type: str, timeout: float = 10.0) -> dict:
    """The next message of type ``message_type`` (others are skipped)."""
    deadline = time.monotonic() + timeout
    while True:
        message = json.loads(websocket.recv(timeout=max(0.01, deadline - time.monotonic())))
        if message["type"] == message_type:
            return message


@pytest.fixture
def server():
    server = FeedbackServer(n_actions=5, trainer="tester", hello={"action_names": action_labels(None, 5)})
    server.start()
    yield server
    server.stop()
    assert not server.running and port_is_closed(server.port)


def reacher_env(n_envs: int = 1):
    return make_vec_env("DiscreteSparseReacher-v0", n_envs=n_envs, seed=0, env_kwargs={"render_mode": "rgb_array"})


def small_model(algorithm=PolicyShapingDQN, **kwargs):
    return algorithm("MlpPolicy", reacher_env(), learning_starts=30, buffer_size=1000, seed=0, **kwargs)


class Training:
    """``model.learn(steps, callback)`` in a thread; ``url`` once the server runs."""

    def __init__(self, model, callback: HumanFeedbackCallback, steps: int, others=()) -> None:
        self.model, self.callback, self.error = model, callback, None
        self.callbacks = [callback, *others] if others else callback
        self.thread = threading.Thread(target=self._learn, args=(steps,), daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 30
        server = None
        while server is None:  # (kept here: a short run can end, and the callback let go of it, at any time)
            assert self.thread.is_alive() and time.monotonic() < deadline, f"no server started ({self.error!r})"
            running = callback.server
            server = running if running is not None and running.running else None
            time.sleep(0.02)
        self.url, self.server = server.url, server

    def _learn(self, steps: int) -> None:
        try:
            self.model.learn(steps, callback=self.callbacks)
        except BaseException as error:
            self.error = error

    def join(self, timeout: float = 60) -> None:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "training did not end"
        assert self.error is None, repr(self.error)


# --- HTTP: the token -------------------------------------------------------------------------------------------


def test_http_needs_the_token(server):
    base = f"http://127.0.0.1:{server.port}"
    for path in ("/", "/?token=", "/?token=wrong", f"/?token={server.token}x", "/app.js", "/style.css?token=abc", "/ws"):
        status, body = http_get(base + path)
        assert status == 403, path
        assert b"<html" not in body and b"WebSocket" not in body
    status, body = http_get(f"{base}/?token={server.token}")
    assert status == 200
    assert b'id="frame"' in body and f"app.js?token={server.token}".encode() in body and b"{{TOKEN}}" not in body
    for path in ("app.js", "style.css"):
        status, body = http_get(f"{base}/{path}?token={server.token}")
        assert status == 200 and len(body) > 500
    assert http_get(f"{base}/../pyproject.toml?token={server.token}")[0] == 404
    assert http_get(f"{base}/server.py?token={server.token}")[0] == 404


# --- the websocket: token, Origin, messages ----------------------------------------------------------------------


def test_websocket_needs_the_token_and_its_own_origin(server):
    for url, given_origin in (
        (ws_url(server, "wrong"), origin(server)),
        (ws_url(server), None),
        (ws_url(server), "http://evil.example"),
        (ws_url(server), f"http://127.0.0.1:{server.port + 1}"),
    ):
        with pytest.raises(InvalidStatus) as error:
            connect(url, origin=given_origin, open_timeout=5).close()
        assert error.value.response.status_code == 403
    assert server.rejected_messages == 3  # the three bad Origins (a bad token is refused before)
    for allowed in (origin(server), f"http://localhost:{server.port}"):
        with connect(ws_url(server), origin=allowed, open_timeout=5) as websocket:
            hello = receive(websocket, "hello")
            assert hello["trainer"] == "tester" and hello["action_names"][4] == "action 4"
    with connect(ws_url(server) + "&trainer=alice", origin=origin(server)) as websocket:
        assert receive(websocket, "hello")["trainer"] == "alice"
    with pytest.raises(InvalidStatus):
        connect(ws_url(server) + "&trainer=%3Cscript%3E", origin=origin(server)).close()


def test_two_origin_headers_are_refused_with_403_and_counted(server):
    """A handshake with two Origin headers (one of them the server's own) is refused, not answered with a 500."""
    import socket

    before = server.rejected_messages
    for origins in ([origin(server), "http://evil.example"], [origin(server), origin(server)]):
        request = (
            f"GET /ws?token={server.token} HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\nUpgrade: websocket\r\n"
            "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
            + "".join(f"Origin: {value}\r\n" for value in origins)
            + "\r\n"
        )
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as raw:
            raw.sendall(request.encode())
            status_line = raw.recv(4096).split(b"\r\n", 1)[0]
        assert status_line.startswith(b"HTTP/1.1 403"), status_line
    assert server.rejected_messages == before + 2


GOOD = {"type": "label", "step": 5, "label": 1, "action": 2, "shown_at": 1.5, "pressed_at": 2.0}


@pytest.mark.parametrize(
    "message, error",
    [
        ("not json", "not JSON"),
        ("[1, 2]", "JSON object"),
        (json.dumps({"type": "hack"}), "unknown message type"),
        (json.dumps({**GOOD, "step": "5"}), "step must be an integer"),
        (json.dumps({**GOOD, "step": 5.0}), "step must be an integer"),
        (json.dumps({**GOOD, "step": True}), "step must be an integer"),
        (json.dumps({**GOOD, "step": -1}), "step must be >= 0"),
        (json.dumps({**GOOD, "label": 2}), "label must be 0 or 1"),
        (json.dumps({**GOOD, "label": 0.5}), "label must be an integer"),
        (json.dumps({**GOOD, "action": 5}), "action must be in"),
        (json.dumps({**GOOD, "action": -1}), "action must be in"),
        (json.dumps({**GOOD, "shown_at": "now"}), "shown_at must be"),
        ('{"type": "label", "step": 1, "label": 1, "action": 1, "pressed_at": NaN}', "pressed_at must be"),
        (json.dumps({**GOOD, "pad": "x" * MAX_MESSAGE_BYTES}), "longer than"),
        (json.dumps({**GOOD, "frames": {"5": 1}}), "frames must be a list"),
        (json.dumps({**GOOD, "frames": [[5, 0.1]]}), r"\[step, appeared, replaced\]"),
        (json.dumps({**GOOD, "frames": [[-1, 0.1, 0]]}), "a step must be an integer >= 0"),
        (json.dumps({**GOOD, "frames": [[1, "x", 0]]}), "finite numbers"),
        (json.dumps({**GOOD, "frames": [[1, 0.1, 0.2]]}), "replaced <= appeared"),
        (json.dumps({**GOOD, "frames": [[1, 0.1, -0.1]]}), "0 <= replaced"),
        (json.dumps({**GOOD, "frames": [[1, 0.1, 0]] * (MAX_PRESS_FRAMES + 1)}), "at most"),
        (b"\x00\x01", "binary"),
        ("[" * 100_000, "longer than"),
    ],
)
def test_bad_messages_are_refused(message, error):
    with pytest.raises(MessageError, match=error):
        parse_message(message, n_actions=5)


def test_good_messages_parse():
    assert parse_message(json.dumps(GOOD), 5) == {**GOOD, "frames": []}
    advice = parse_message(json.dumps({"type": "advice", "step": 3, "action": 4}), 5)
    assert advice == {"type": "advice", "step": 3, "action": 4, "shown_at": None, "pressed_at": None, "frames": []}
    framed = parse_message(json.dumps({**GOOD, "frames": [[5, 0.05, 0], [4, 0.1, 0.05]]}), 5)
    assert framed["frames"] == [(5, 0.05, 0.0), (4, 0.1, 0.05)]
    assert parse_message('{"type": "pause"}', 5) == {"type": "pause"}


def test_bad_messages_over_the_socket_are_answered_and_counted(server):
    with connect(ws_url(server), origin=origin(server)) as websocket:
        receive(websocket, "hello")
        server.publish_frame({"type": "frame", "step": 5, "action": 2}, sent=(5, 2))  # labels for step 5 are accepted
        receive(websocket, "frame")
        bad = ["garbage", json.dumps({**GOOD, "label": 7}), json.dumps({**GOOD, "step": 6}), json.dumps({**GOOD, "action": 3})]
        for message in bad:
            websocket.send(message)
            assert receive(websocket, "error")["message"]
        websocket.send(b"binary")
        assert "binary" in receive(websocket, "error")["message"]
        assert server.rejected_messages == 5
        websocket.send(json.dumps(GOOD))
        websocket.send(json.dumps({"type": "advice", "step": 5, "action": 4}))
        websocket.send(json.dumps({"type": "pause"}))
        deadline = time.monotonic() + 5
        events = []
        while len(events) < 4 and time.monotonic() < deadline:  # connected, the label, the advice, the pause
            if not server.events.empty():
                events.append(server.events.get())
            time.sleep(0.005)
    kinds = [(type(event).__name__, getattr(event, "kind", getattr(event, "command", None))) for event in events]
    assert kinds == [
        ("ControlEvent", "connected"),
        ("LabelEvent", "critique"),
        ("LabelEvent", "advice"),
        ("ControlEvent", "pause"),
    ]
    label = events[1]
    assert (label.timestep, label.action, label.label, label.trainer, label.shown_at) == (5, 2, 1, "tester", 1.5)
    assert server.rejected_messages == 5


def test_key_presses_are_rate_limited():
    server = FeedbackServer(n_actions=5, max_presses_per_second=1.0)  # a burst of 2, then one a second
    server.start()
    try:
        started = time.monotonic()
        # (close_timeout: the client, which reads no more, does not see the server's closing frame behind the errors)
        with connect(ws_url(server), origin=origin(server), close_timeout=1) as websocket:
            receive(websocket, "hello")
            server.publish_frame({"type": "frame", "step": 0, "action": 1}, sent=(0, 1))
            receive(websocket, "frame")
            for _ in range(40):
                websocket.send(json.dumps({"type": "label", "step": 0, "label": 1, "action": 1}))
            assert "too many key presses" in receive(websocket, "error")["message"]
            deadline = time.monotonic() + 5
            while server.rejected_messages + server.events.qsize() < 41 and time.monotonic() < deadline:
                time.sleep(0.01)  # (every message handled: "connected", then the 40)
            elapsed = time.monotonic() - started
        labels = 0
        while not server.events.empty():
            labels += type(server.events.get()).__name__ == "LabelEvent"
        assert 2 <= labels <= 2 + int(elapsed) + 1, (labels, elapsed)
        assert server.rejected_messages == 40 - labels
    finally:
        server.stop()
    limiter = RateLimiter(rate=1000.0, burst=2)
    assert limiter.allow() and limiter.allow()
    time.sleep(0.01)
    assert limiter.allow()
    with pytest.raises(ValueError):
        RateLimiter(0.0, 1)


# --- the callback ---------------------------------------------------------------------------------------------------


def test_the_host_warning_and_bad_parameters():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        HumanFeedbackCallback()
        HumanFeedbackCallback(host="localhost")
    with pytest.warns(UserWarning, match="anyone who can reach it"):
        HumanFeedbackCallback(host="0.0.0.0")
    for kwargs in ({"fps": 0}, {"reaction_time": -0.1}, {"feedback_stop": -1}, {"port": -5}, {"jpeg_quality": 0}):
        with pytest.raises(ValueError):
            HumanFeedbackCallback(**kwargs)
    for weight in (-0.1, 1.5, "half"):
        with pytest.raises(ValueError, match=r"advice_others_weight must be in \[0, 1\]"):
            HumanFeedbackCallback(advice_others_weight=weight)
    # The ring keeps at least 10 seconds of frames at the fastest pace
    assert HumanFeedbackCallback(fps=10).history >= 100
    assert HumanFeedbackCallback(fps=10, history=5000).history == 5000


def test_an_env_that_does_not_render_is_refused_before_training():
    # (make_vec_env makes rgb_array environments unless told otherwise)
    env = make_vec_env("DiscreteSparseReacher-v0", n_envs=1, seed=0, env_kwargs={"render_mode": None})
    model = PolicyShapingDQN("MlpPolicy", env, learning_starts=30, buffer_size=1000, seed=0)
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        model.learn(100, callback=HumanFeedbackCallback(wait_for_viewer=False))
    assert model.num_timesteps == 0
    assert not server_threads()


class CountRenders(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.renders = 0

    def _init_callback(self) -> None:
        env = self.training_env.envs[0]
        render = env.render

        def counting_render():
            self.renders += 1
            return render()

        env.render = counting_render

    def _on_step(self) -> bool:
        return True


def test_without_a_page_nothing_is_rendered_and_the_server_stops(tmp_path):
    model = small_model(feedback_stop=100)
    counter = CountRenders()
    callback = HumanFeedbackCallback(wait_for_viewer=False, feedback_stop=100, fps=1, feedback_log=tmp_path / "log.jsonl")
    started = time.perf_counter()
    model.learn(300, callback=[counter, callback])
    assert time.perf_counter() - started < 100 / 1 / 4  # not paced at 1 frame a second (100 s): nobody watches
    assert counter.renders == 1  # only the check when training starts: no frame
    assert callback.server is None and not server_threads()
    assert len(model.feedback_buffer) == 0 and (tmp_path / "log.jsonl").read_text() == ""
    # The feedback network's training knows the callback's feedback_stop
    callbacks = model._init_callback([callback], False)
    assert find_callback(callbacks, FeedbackTrainingCallback).stop == 100


def test_a_failing_learn_stops_the_server_and_a_second_learn_starts_another():
    class Fail(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 80:
                raise RuntimeError("boom")
            return True

    model = small_model(TamerDQN)
    callback = HumanFeedbackCallback(wait_for_viewer=False)
    ports = []

    class NotePort(BaseCallback):
        def _on_training_start(self) -> None:
            ports.append(callback.server.port)

        def _on_step(self) -> bool:
            return True

    with pytest.raises(RuntimeError, match="boom"):
        model.learn(200, callback=[callback, NotePort(), Fail()])
    deadline = time.monotonic() + 5
    while server_threads() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not server_threads() and port_is_closed(ports[0])
    assert callback.url is None  # no dead address
    model.learn(100, callback=[callback, NotePort()], reset_num_timesteps=False)
    assert len(ports) == 2 and callback.server is None and not server_threads()
    assert port_is_closed(ports[1])


def test_labels_over_the_websocket_reach_the_buffer_and_the_log(tmp_path):
    """A client that speaks the page's protocol: critique, advice, a step too old, a step never sent, pause."""
    model = small_model()
    callback = HumanFeedbackCallback(
        fps=200, feedback_stop=300, reaction_time=0, trainer="bob", feedback_log=tmp_path / "log.jsonl"
    )
    # A short ring, to find a step that is no longer kept, and long enough (0.3 s at 200 fps) for the frame labelled
    # below, the last one received before the pause, to be kept when the pause takes effect on a loaded machine
    callback.history = 60
    training = Training(model, callback, steps=400)
    server = training.server
    with connect(ws_url(server), origin=origin(server)) as websocket:
        assert receive(websocket, "hello")["action_names"] == list(KNOWN_TASKS[SPARSE_REACHER_ID].action_names)
        old = receive(websocket, "frame")
        assert old["image"].startswith("data:image/jpeg;base64,")
        for _ in range(80):
            frame = receive(websocket, "frame")
        websocket.send(json.dumps({"type": "pause"}))
        while not receive(websocket, "state")["paused"]:
            pass
        paused_at = model.num_timesteps
        labelled = frame
        step, action = frame["step"], frame["action"]
        websocket.send(json.dumps({"type": "label", "step": step, "label": 0, "action": action, "pressed_at": 3.0}))
        assert receive(websocket, "ack")["step"] == step
        advice = (action + 1) % 5
        others = [other for other in range(5) if other != advice]
        websocket.send(json.dumps({"type": "advice", "step": step, "action": advice}))
        ack = receive(websocket, "ack")  # advice labels the named action 1 and each other one 0 (AdviceTeacher's rule)
        assert ack["actions"] == [advice, *others] and ack["labels_given"] == [1, 0, 0, 0, 0]
        websocket.send(json.dumps({"type": "label", "step": old["step"], "label": 1, "action": old["action"]}))
        assert "label refused" in receive(websocket, "error")["message"]  # (by the ring, or by the server if older)
        websocket.send(json.dumps({"type": "label", "step": 10**6, "label": 1, "action": 0}))
        assert "not shown" in receive(websocket, "error")["message"]
        time.sleep(0.3)
        assert model.num_timesteps == paused_at  # paused: the training thread waits
        websocket.send(json.dumps({"type": "resume"}))
        frame = receive(websocket, "frame")
        assert frame["step"] > step
        websocket.send("{bad")
        receive(websocket, "error")
        while receive(websocket, "state", timeout=30)["feedback"]:  # until the feedback period ends
            pass
        messages = [json.loads(raw) for raw in websocket]  # until the server closes the socket at the end of learn()
    assert [message["type"] for message in messages][-1] == "end"
    training.join()
    buffer = model.feedback_buffer
    assert len(buffer) == 5  # (the advice's "the action taken was wrong" was given already: it counts once)
    assert buffer.timesteps[:5].tolist() == [step] * 5
    assert buffer.actions[:5].tolist() == [action, advice, *[other for other in others if other != action]]
    assert buffer.labels[:5].ravel().tolist() == [0.0, 1.0, 0.0, 0.0, 0.0]
    assert buffer.weights[:5].tolist() == [1.0, 1.0, 0.5, 0.5, 0.5]  # (the critique's 0, given again by the advice)
    assert {buffer.trainer_of(index) for index in range(5)} == {"bob"}
    records = list(FeedbackLog(tmp_path / "log.jsonl").records())
    assert [(r["timestep"], r["action"], r["label"], r["kind"], r["trainer"], r.get("repeat", False)) for r in records] == [
        (step, action, 0, "critique", "bob", False),
        (step, advice, 1, "advice", "bob", True),  # (its "the action taken was wrong" was given already)
    ]
    assert [[frame["timestep"], frame["taken"], frame["weight"]] for frame in records[1]["credit"]] == [[step, action, 1.0]]
    assert (records[1]["others_weight"], records[1]["n_actions"]) == (0.5, 5)  # (how to rebuild its labels)
    rebuilt = FeedbackLog(tmp_path / "log.jsonl").to_buffer(model.observation_space, model.action_space)
    assert len(rebuilt) == 5 and rebuilt.actions[:5].tolist() == buffer.actions[:5].tolist()
    assert rebuilt.labels[:5].tolist() == buffer.labels[:5].tolist()
    assert rebuilt.weights[:5].tolist() == buffer.weights[:5].tolist()
    assert records[0]["pressed_at"] == 3.0 and records[0]["connection"] == 1
    np.testing.assert_allclose(records[0]["observation"], buffer.observations[0], rtol=1e-6)
    np.testing.assert_allclose(labelled["observation"], buffer.observations[0], rtol=1e-6)  # the step shown
    assert callback.refused_labels + server.rejected_messages == 3  # the old step, the step never sent, "{bad"
    assert not server_threads() and port_is_closed(server.port)


def test_a_page_labels_only_frames_it_was_sent_and_only_during_the_feedback_period():
    model = small_model()
    callback = HumanFeedbackCallback(fps=100, feedback_stop=300, reaction_time=0, trainer="ann")
    training = Training(model, callback, steps=5000)
    server = training.server
    with connect(ws_url(server), origin=origin(server)) as first:
        receive(first, "hello")
        seen = receive(first, "frame")
        for _ in range(20):
            latest = receive(first, "frame")
        with connect(ws_url(server), origin=origin(server)) as second:  # a page that opens later
            receive(second, "hello")
            second.send(json.dumps({"type": "label", "step": seen["step"], "label": 1, "action": seen["action"]}))
            assert "was not shown on this page" in receive(second, "error")["message"]
        first.send(json.dumps({"type": "label", "step": seen["step"], "label": 1, "action": seen["action"]}))
        assert receive(first, "ack")["step"] == seen["step"]  # the page that was shown it may
        while receive(first, "state", timeout=30)["feedback"]:  # until the feedback period ends
            pass
        first.send(json.dumps({"type": "pause"}))
        while not receive(first, "state")["paused"]:
            pass
        assert latest["step"] < callback.feedback_stop
        first.send(json.dumps({"type": "label", "step": latest["step"], "label": 0, "action": latest["action"]}))
        assert "feedback finished at step 300, label refused" in receive(first, "error")["message"]
        first.send(json.dumps({"type": "resume"}))
        for _ in first:  # until the server closes the socket at the end of learn()
            pass
    training.join()
    assert len(model.feedback_buffer) == 1 and callback.refused_labels == 1


def test_the_same_step_and_action_labelled_again_counts_once_and_the_last_label_wins(tmp_path):
    model = small_model(consistency="auto")
    log = tmp_path / "log.jsonl"
    callback = HumanFeedbackCallback(fps=100, feedback_stop=300, reaction_time=0, trainer="ann", feedback_log=log)
    training = Training(model, callback, steps=400)
    server = training.server
    with connect(ws_url(server), origin=origin(server)) as websocket:
        receive(websocket, "hello")
        frame = receive(websocket, "frame")
        websocket.send(json.dumps({"type": "pause"}))
        while not receive(websocket, "state")["paused"]:
            pass
        step, action = frame["step"], frame["action"]
        for label, replaced in ((1, 0), (0, 1), (0, 1)):
            websocket.send(json.dumps({"type": "label", "step": step, "label": label, "action": action}))
            assert receive(websocket, "ack")["replaced"] == replaced
        websocket.send(json.dumps({"type": "advice", "step": step, "action": (action + 1) % 5}))
        ack = receive(websocket, "ack")  # advice: the named action and three others are new, the taken one given again
        assert ack["actions"][:1] == [(action + 1) % 5] and sorted(ack["actions"]) == list(range(5))
        assert ack["replaced"] == 1
        websocket.send(json.dumps({"type": "resume"}))
        for _ in websocket:  # until the end of learn()
            pass
    training.join()
    buffer = model.feedback_buffer
    assert len(buffer) == 5 and callback.labels_given == 5 and buffer.relabelled == 3
    assert buffer.actions[:2].tolist() == [action, (action + 1) % 5] and buffer.labels[:5].tolist() == [0.0, 1.0, 0, 0, 0]
    # The advice's half-weight 0 for the taken action, the label it had already: it keeps its full weight
    assert buffer.weights[:5].tolist() == [1.0, 1.0, 0.5, 0.5, 0.5]
    assert len(model.consistency_estimator) == 5  # estimated afresh from the labels as they now are
    records = list(FeedbackLog(log).records())
    assert [r.get("repeat", False) for r in records] == [False, True, True, True]  # every press, and what it was
    rebuilt = FeedbackLog(log).to_buffer(model.observation_space, model.action_space)
    assert len(rebuilt) == 5 and rebuilt.labels[:5].tolist() == [0.0, 1.0, 0, 0, 0]
    assert rebuilt.weights[:5].tolist() == [1.0, 1.0, 0.5, 0.5, 0.5]
    summary = FeedbackLog(log).summary()
    assert summary["labels"] == 5 and summary["replaced"] == 3


# --- review findings: shutdown, floods, names, origins, frames, ports, a dead server ---------------------------------


def silent_page(port: int, token: str) -> socket.socket:
    """A websocket client that finishes its handshake and then never reads (a tiny receive buffer)."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        f"GET /ws?token={token} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nOrigin: http://127.0.0.1:{port}\r\n\r\n".encode()
    )
    return sock


class LastStep(BaseCallback):
    """When the first and the last step were taken."""

    def __init__(self) -> None:
        super().__init__()
        self.first = self.at = None

    def _on_step(self) -> bool:
        self.at = time.perf_counter()
        self.first = self.first or self.at
        return True


def test_a_page_that_stops_reading_and_a_silent_connection_do_not_hold_up_the_end_of_training():
    model = small_model(feedback_stop=150)
    callback, last = HumanFeedbackCallback(fps=150, feedback_stop=150, wait_for_viewer=True), LastStep()
    thread = threading.Thread(target=lambda: model.learn(200, callback=[callback, last]), daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while callback.url is None and time.monotonic() < deadline:
        time.sleep(0.02)
    server = callback.server
    bare = socket.create_connection(("127.0.0.1", server.port))  # a TCP connection that sends nothing
    stuck = silent_page(server.port, server.token)  # a page that never reads: frames pile up until it is cut off
    try:
        thread.join(30)
        assert not thread.is_alive(), "training did not end"
        # (by design about FLUSH_TIMEOUT + CLOSE_TIMEOUT; 10 s and a RuntimeError out of learn() before)
        assert time.perf_counter() - last.at < FLUSH_TIMEOUT + CLOSE_TIMEOUT + 3.0
        assert model.num_timesteps == 200 and callback.server is None and callback.url is None
        assert not server_threads() and port_is_closed(server.port)
    finally:
        bare.close()
        stuck.close()


def test_a_flood_of_control_messages_is_refused_and_training_keeps_its_pace():
    model = small_model(feedback_stop=100)
    callback, last = HumanFeedbackCallback(fps=50, feedback_stop=100), LastStep()
    training = Training(model, callback, steps=100, others=[last])
    server = training.server
    with connect(ws_url(server), origin=origin(server)) as websocket:
        for _ in range(2000):
            websocket.send('{"type": "resume"}')
        with contextlib.suppress(Exception):
            for _ in websocket:  # (read until the end of training)
                pass
    training.join()
    assert server.rejected_messages >= 2000 - 40  # a burst of 10 controls, then 5 a second
    assert 99 / 50 - 0.05 <= last.at - last.first <= 100 / 50 + 4  # paced at 50 frames a second, not stalled


def test_the_queue_for_the_training_thread_is_bounded_whatever_the_pages_send():
    from sb3_policy_shaping.human.server import MAX_QUEUED_EVENTS

    server = FeedbackServer(n_actions=5, max_presses_per_second=1e6)  # no rate limit to speak of: the queue's bound
    server.start()
    try:
        with connect(ws_url(server), origin=origin(server), close_timeout=1) as websocket:
            receive(websocket, "hello")
            server.publish_frame({"type": "frame", "step": 0, "action": 1}, sent=(0, 1))
            receive(websocket, "frame")
            for _ in range(1000):  # nobody drains the queue: a training thread that has fallen behind
                websocket.send(json.dumps({"type": "label", "step": 0, "label": 1, "action": 1}))
            deadline = time.monotonic() + 10
            while server.rejected_messages + server.events.qsize() < 1001 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert "the training is busy" in receive(websocket, "error")["message"]
            assert server.events.qsize() == MAX_QUEUED_EVENTS  # ("connected", then the first labels)
            assert server.rejected_messages == 1001 - MAX_QUEUED_EVENTS  # (before "disconnected" is queued)
    finally:
        server.stop()


def test_a_trainer_name_the_page_would_refuse_is_refused_at_once():
    for make in (lambda name: HumanFeedbackCallback(trainer=name), lambda name: FeedbackServer(5, trainer=name)):
        for name in ("Dr. O'Neil", "", "a/b", "x" * 65):
            with pytest.raises(ValueError, match=r"trainer must be .*-_\.@"):
                make(name)
        make("Dr. O Neil-2 @lab_1")


def test_allowed_origins_bracket_ipv6_hosts():
    server = FeedbackServer(5, host="fe80::1", port=8123)
    assert server.allowed_origins(None) == {"http://[fe80::1]:8123"}
    server = FeedbackServer(5, host="::1", port=8123)
    assert server.allowed_origins(None) == {"http://[::1]:8123", "http://127.0.0.1:8123", "http://localhost:8123"}
    server = FeedbackServer(5, host="::", port=8123)
    assert "http://[::1]:8123" in server.allowed_origins("[::1]:8123")


def test_a_frame_counts_as_sent_only_once_it_goes_to_a_page(server):
    connection = _Connection(1, None, "t", 5.0)
    connection.push("a", FRAME, (3, 1))
    connection.push("b", FRAME, (4, 2))  # replaces the frame of step 3, which never goes out
    assert [item[2] for item in connection.outgoing] == [(4, 2)]
    server.publish_frame({"type": "frame", "step": 9}, sent=(9, 1))  # no page connected: goes nowhere
    with connect(ws_url(server), origin=origin(server)) as websocket:
        receive(websocket, "hello")
        server.publish_frame({"type": "frame", "step": 5}, sent=(5, 2))
        assert receive(websocket, "frame")["step"] == 5
        websocket.send(json.dumps({**GOOD, "step": 9, "action": 1}))
        assert "not shown" in receive(websocket, "error")["message"]
        websocket.send(json.dumps(GOOD))  # step 5, action 2: shown
        deadline = time.monotonic() + 5
        events = []
        while len(events) < 2 and time.monotonic() < deadline:
            while not server.events.empty():
                events.append(server.events.get())
            time.sleep(0.01)
    assert [type(event).__name__ for event in events] == ["ControlEvent", "LabelEvent"]  # "connected", the label
    assert (events[1].timestep, events[1].action) == (5, 2) and server.rejected_messages == 1


class BrokenRender(gym.Wrapper):
    def render(self):
        raise RuntimeError("no GL context")


def test_an_env_that_claims_rgb_array_but_cannot_render_fails_before_training():
    kwargs = {"render_mode": "rgb_array"}
    env = make_vec_env("DiscreteSparseReacher-v0", n_envs=1, env_kwargs=kwargs, wrapper_class=BrokenRender)
    model = PolicyShapingDQN("MlpPolicy", env, learning_starts=30, buffer_size=1000, seed=0)
    with pytest.raises(RuntimeError, match=r"render_mode='rgb_array'.*cannot render: no GL context"):
        model.learn(100, callback=HumanFeedbackCallback(wait_for_viewer=False))
    assert model.num_timesteps == 0 and not server_threads()


def test_a_busy_port_is_a_clear_error_and_leaves_no_log_open(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        callback = HumanFeedbackCallback(port=port, wait_for_viewer=False, feedback_log=tmp_path / "log.jsonl")
        with pytest.raises(OSError, match=f"port={port} is in use"):
            small_model().learn(50, callback=callback)
    assert not (tmp_path / "log.jsonl").exists() and callback.log_writer is None and not server_threads()


def test_training_waiting_for_a_page_stops_when_the_server_dies(capsys):
    model = small_model()
    callback = HumanFeedbackCallback(wait_for_viewer=True, feedback_stop=50)
    training = Training(model, callback, steps=100)
    time.sleep(0.3)  # (training waits for a page)
    training.server.stop()
    training.thread.join(10)
    assert not training.thread.is_alive()
    assert isinstance(training.error, RuntimeError) and "feedback server stopped" in str(training.error)
    assert capsys.readouterr().out.count("token=") == 1  # the address is printed once
    assert not server_threads()


def test_pause_works_after_the_feedback_period():
    model = small_model(feedback_stop=20)
    stop = threading.Event()

    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            return not stop.is_set()

    callback = HumanFeedbackCallback(fps=100, feedback_stop=20, wait_for_viewer=False)
    training = Training(model, callback, steps=1_000_000, others=[Stop()])
    server = training.server
    with connect(ws_url(server), origin=origin(server)) as websocket:
        while receive(websocket, "state")["feedback"]:
            pass
        websocket.send('{"type": "pause"}')
        while not receive(websocket, "state")["paused"]:
            pass
        at = model.num_timesteps
        time.sleep(0.3)
        assert model.num_timesteps == at and at >= 20
        websocket.send('{"type": "resume"}')
        while receive(websocket, "state")["paused"]:
            pass
        deadline = time.monotonic() + 10
        while model.num_timesteps == at and time.monotonic() < deadline:
            time.sleep(0.01)
        assert model.num_timesteps > at
        stop.set()
    training.join()
