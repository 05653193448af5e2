"""The teaching page in a real browser (Playwright driving Debian's Chromium): frames, keys, buttons, pause, pace."""

import io
import json
import os
import pathlib
import shutil
import time

import numpy as np
from PIL import Image

from sb3_policy_shaping import SPARSE_REACHER_ID
from sb3_policy_shaping.human import FeedbackLog, FeedbackServer, HumanFeedbackCallback
from sb3_policy_shaping.human.server import LabelEvent
from sb3_policy_shaping.human.tasks import KNOWN_TASKS

from .test_human_server import Training, port_is_closed, server_threads, small_model

ROOT = pathlib.Path(__file__).resolve().parents[1]


def text(page, element_id: str) -> str:
    return page.inner_text(f"#{element_id}")


def wait_for_text(page, element_id: str, expected: str, timeout: float = 15_000) -> None:
    page.wait_for_function(
        "([id, expected]) => document.getElementById(id).textContent === expected", arg=[element_id, expected], timeout=timeout
    )


def wait_until_step_passes(page, step: int, timeout: float = 15_000) -> int:
    page.wait_for_function("(step) => Number(document.getElementById('step').textContent) > step", arg=step, timeout=timeout)
    return int(text(page, "step"))


# Every text the status line took, in order: from the text nodes each assignment put in, so that two assignments in
# one task are both seen (and a text shown for less than a frame of the browser)
WATCH_STATUS = """
window.__statuses = [];
new MutationObserver((records) => {
    for (const record of records) {
        if (record.target.id !== "status") continue;
        for (const node of record.addedNodes) {
            if (window.__statuses[window.__statuses.length - 1] !== node.textContent) window.__statuses.push(node.textContent);
        }
    }
}).observe(document, {subtree: true, childList: true});
"""


def test_the_page_without_the_token_gets_403(page):
    model = small_model()
    callback = HumanFeedbackCallback(fps=100, feedback_stop=60)
    training = Training(model, callback, steps=100)
    base = training.url.split("?")[0]
    for address in (base, base + "?token=wrong", base + "app.js"):
        response = page.goto(address)
        assert response.status == 403
        assert page.locator("#frame").count() == 0
    page.goto(training.url)  # with the token: the page, which lets the training run
    training.join()
    assert not server_threads()


def test_a_person_teaches_through_the_page(page, tmp_path):
    model = small_model(feedback_stop=400)
    log = tmp_path / "teaching.jsonl"
    callback = HumanFeedbackCallback(fps=40, feedback_stop=400, reaction_time=0, trainer="carol", feedback_log=log)
    training = Training(model, callback, steps=450)
    page.add_init_script(WATCH_STATUS)
    page.goto(training.url)

    # Frames come: a non-blank image, the step and the action by name
    wait_for_text(page, "status", "connected")
    first = wait_until_step_passes(page, -1)
    assert text(page, "action") in KNOWN_TASKS[SPARSE_REACHER_ID].action_names
    assert wait_until_step_passes(page, first + 3) > first + 3
    pixels = np.asarray(Image.open(io.BytesIO(page.locator("#frame").screenshot())).convert("RGB"), dtype=np.float64)
    assert pixels.shape[0] > 300 and pixels.shape[1] > 300  # a large frame
    assert pixels.std() > 10 and len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50  # a picture, not a blank
    assert page.is_hidden("#observation")
    page.keyboard.press("o")
    assert page.is_visible("#observation")

    # Space pauses: the step counter stops, and the training thread waits
    page.keyboard.press(" ")
    wait_for_text(page, "status", "paused")
    step = int(text(page, "step"))
    taken = int(page.get_attribute("#action", "data-action"))
    observation = json.loads(page.get_attribute("#observation", "data-values"))
    at = model.num_timesteps
    time.sleep(0.5)
    assert int(text(page, "step")) == step and model.num_timesteps == at

    # Keys and buttons label the step on screen (reaction_time=0)
    other = (taken + 1) % 5
    # The same step and action labelled again counts once, the last label winning (the page says so)
    again = " (it replaces your earlier label of this step)"
    presses = [
        (lambda: page.keyboard.press("ArrowRight"), "right recorded", 1),
        (lambda: page.keyboard.press("b"), "wrong recorded" + again, 1),
        # Advice: `other` right, each other action wrong (at half weight), `taken` among them again
        (lambda: page.keyboard.press(str(other)), "advice recorded" + again, 5),
        (lambda: page.click("#button-wrong"), "wrong recorded" + again, 5),
        (lambda: page.click(f"#button-advice-{taken}"), "advice recorded" + again, 5),  # advice for the action taken
        (lambda: page.keyboard.press("ArrowLeft"), "wrong recorded" + again, 5),
        (lambda: page.keyboard.press("g"), "right recorded" + again, 5),
    ]
    for press, said, labels in presses:
        press()
        wait_for_text(page, "message", f"step {step}: {said}")
        wait_for_text(page, "labels", str(labels))
    wait_for_text(page, "presses", str(len(presses)))  # (the labels count those a press gives: 5 for a digit)
    # (make figures sets SB3PS_SCREENSHOT: the screenshot of the README and the docs)
    page.screenshot(path=str(tmp_path / "teach_page.png"))
    if os.environ.get("SB3PS_SCREENSHOT"):
        shutil.copy(tmp_path / "teach_page.png", os.environ["SB3PS_SCREENSHOT"])
    buffer = model.feedback_buffer
    rest = [action for action in range(5) if action not in (taken, other)]
    assert len(buffer) == 5 and buffer.relabelled == 10
    assert buffer.timesteps[:5].tolist() == [step] * 5
    assert buffer.actions[:5].tolist() == [taken, other, *rest]
    assert buffer.labels[:5].ravel().tolist() == [1, 0, 0, 0, 0]  # the last presses: "g" about `taken`, advice for it
    # (a label given again takes the weight of the press that gave it: `other`'s 0 from the advice for `taken`)
    assert buffer.weights[:5].tolist() == [1, 0.5, 0.5, 0.5, 0.5]
    assert {buffer.trainer_of(index) for index in range(5)} == {"carol"}
    np.testing.assert_allclose(buffer.observations[:5], np.tile(observation, (5, 1)), rtol=1e-6)  # the step shown
    records = list(FeedbackLog(log).records())  # every press is recorded, and whether it replaced an earlier label
    assert [r["kind"] for r in records] == ["critique"] * 2 + ["advice", "critique", "advice", "critique", "critique"]
    assert [r.get("repeat", False) for r in records] == [False] + [True] * 6
    assert all(r["timestep"] == step and r["trainer"] == "carol" and r["env_index"] == 0 for r in records)
    assert all(r["pressed_at"] >= r["shown_at"] > 1e9 for r in records)

    # A bad message on a websocket of the page's origin is answered and counted; training goes on
    reply = page.evaluate(
        """() => new Promise((resolve) => {
            const socket = new WebSocket(`ws://${location.host}/ws${location.search}`);
            socket.onmessage = (event) => { const m = JSON.parse(event.data); if (m.type === "error") resolve(m.message); };
            socket.onopen = () => socket.send('{"type": "label", "step": "x"}');
        })"""
    )
    assert "step must be an integer" in reply
    assert training.server.rejected_messages == 1
    assert len(model.feedback_buffer) == 5

    # The pause button resumes; "+" makes it faster
    page.click("#button-pause")
    wait_for_text(page, "status", "connected")
    wait_until_step_passes(page, step)
    fps = float(text(page, "fps"))
    for _ in range(3):
        page.keyboard.press("+")
    page.wait_for_function("(fps) => Number(document.getElementById('fps').textContent) > fps * 3", arg=fps)

    # After feedback_stop: the page says so, shows progress; at the end of learn() the server is gone. (At 8x the
    # speed a loaded page can fall behind: then it shows "feedback finished" for a moment only, and learn() may have
    # ended, and the callback dropped its server, before the test gets here.)
    page.wait_for_function(
        "() => ['feedback finished', 'training ended'].includes(document.getElementById('status').textContent)",
        timeout=40_000,
    )
    port = training.server.port  # (the server the training started with)
    training.join()
    wait_for_text(page, "status", "training ended")
    statuses = page.evaluate("() => window.__statuses")
    assert "feedback finished" in statuses and statuses.index("feedback finished") < statuses.index("training ended")
    assert int(text(page, "episodes")) >= 8  # 400 steps of 50-step episodes
    assert port_is_closed(port) and not server_threads()
    assert model.logger.name_to_value["feedback/rejected_messages"] == 1  # (recorded at the end of training)


def test_a_late_key_press_labels_the_frame_shown_reaction_time_before(page, tmp_path):
    """reaction_time = 0.5 s at 20 frames a second: a press labels the step that was on screen 0.5 s earlier (by the
    page's clock: the test notes when each step appeared, so a loaded machine that shows frames late does not matter)."""
    model = small_model(feedback_stop=100)
    log = tmp_path / "late.jsonl"
    callback = HumanFeedbackCallback(fps=20, feedback_stop=100, reaction_time=0.5, feedback_log=log)
    training = Training(model, callback, steps=110)
    page.goto(training.url)
    page.evaluate(
        """() => { window.__shown = [];
            new MutationObserver(() => window.__shown.push([Number(document.getElementById('step').textContent),
                                                             Date.now() / 1000]))
                .observe(document.getElementById('step'), {childList: true, characterData: true, subtree: true}); }"""
    )
    wait_until_step_passes(page, 20)
    page.wait_for_function("() => window.__shown.length > 0 && Date.now() / 1000 - window.__shown[0][1] > 1")
    page.keyboard.press("g")
    page.wait_for_function("() => document.getElementById('labels').textContent === '1'", timeout=15_000)
    shown = page.evaluate("() => window.__shown")
    (record,) = FeedbackLog(log).records()
    target = record["pressed_at"] - 0.5
    assert record["pressed_at"] - record["shown_at"] >= 0.5  # a frame shown at least reaction_time before the press
    # The step labelled is the one on screen at press - 0.5 s (0.05 s of slack: the observer notes a step just after
    # the page does)
    on_screen = [step for step, at in shown if at <= target + 0.05]
    assert on_screen and record["timestep"] in on_screen[-2:], (record, shown)
    later = [step for step, at in shown if at > target + 0.05]
    assert later and record["timestep"] < later[0]  # not a frame shown after that moment (the one on screen)
    assert model.feedback_buffer.timesteps[0] == record["timestep"]
    training.join()


def test_advice_buttons_for_any_action_and_the_end_of_an_episode(page):
    """A page from a bare server with 12 actions: the button of action 11 advises it (only 0..9 have keys), and a
    frame of a step that ended an episode says that the new episode is shown."""
    names = [f"move {index}" for index in range(12)]
    hello = {"action_names": names, "reaction_time": 0, "advice_others_weight": 0}
    server = FeedbackServer(n_actions=12, trainer="eve", hello=hello)
    server.start()
    try:
        page.goto(server.url)
        wait_for_text(page, "status", "connected")
        state = {"labels": 0, "episode_return": 0.0, "episodes": 1, "returns": [1.0], "temperature": 1.0,
                 "schedule_name": "beta", "schedule": 0.5, "feedback": True, "paused": False, "fps": 10.0,
                 "feedback_stop": 100}  # fmt: skip
        image = (
            "data:image/png;base64,"
            "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8BQDwAEhQGAhKmMIQAAAABJRU5ErkJggg=="
        )
        frame = {"type": "frame", "image": image, "step": 7, "action": 3, "action_name": names[3], "observation": [0.0]}
        server.publish_frame({**frame, "done": True, **state}, sent=(7, 3))
        wait_for_text(page, "step", "7")
        assert text(page, "advice-note") == "the right action was that one (the other actions are not labelled)"
        assert page.is_visible("#episode-end") and "episode ended: new episode shown" in text(page, "episode-end")
        assert page.locator("#button-advice-11 kbd").count() == 0 and page.locator("#button-advice-9 kbd").count() == 1
        page.click("#button-advice-11")
        deadline = time.monotonic() + 10
        events = []
        while time.monotonic() < deadline and not any(isinstance(event, LabelEvent) for event in events):
            while not server.events.empty():
                events.append(server.events.get())
            time.sleep(0.01)
        (label,) = [event for event in events if isinstance(event, LabelEvent)]
        assert (label.timestep, label.action, label.kind, label.trainer) == (7, 11, "advice", "eve")
        server.publish_frame({**frame, "step": 8, "done": False, **state}, sent=(8, 3))
        wait_for_text(page, "step", "8")
        assert page.is_hidden("#episode-end")
    finally:
        server.stop()


def test_the_page_explains_the_task_and_ends_with_where_things_were_saved(page, tmp_path):
    """The sparse Reacher's page: its goal, its actions by joint and direction, the observation's entries by name,
    the measured frame rate; at the end, a screen that says training ended and where the model and the log are."""
    model = small_model(feedback_stop=60)
    log = tmp_path / "labels.jsonl"
    callback = HumanFeedbackCallback(fps=40, feedback_stop=60, feedback_log=log, model_path=tmp_path / "model.zip")
    training = Training(model, callback, steps=120)
    page.goto(training.url)
    wait_until_step_passes(page, 5)
    assert "fingertip" in text(page, "task") and "red target" in text(page, "task")
    names = [page.inner_text(f"#button-advice-{index}").strip() for index in range(5)]
    assert names[0] == "idle 0" and names[1].startswith("shoulder") and "counter-clockwise" in names[1]
    assert page.is_hidden("#directional-note")  # (the Reacher's actions are not left and right)
    # A digit names the right action; the page says what it does to the others (AdviceTeacher's rule)
    assert "each other action: not right, at weight 0.5" in text(page, "advice-note")
    page.keyboard.press("o")
    assert "fingertip - target x" in text(page, "observation")
    page.wait_for_function("() => Number(document.getElementById('fps-measured').textContent) > 5")
    # The buttons and the keys show g and b first
    assert page.inner_text("#button-right").split()[-2:] == ["g", "→"]
    training.join()
    wait_for_text(page, "status", "training ended")
    assert page.is_visible("#end-screen")
    end = text(page, "end-screen")
    assert "Training ended" in end and str(tmp_path / "model.zip") in end and str(log) in end
    assert "0 labels given (0 key presses) over 120 steps" in end
    assert page.is_disabled("#button-right") and page.is_disabled("#button-advice-0")
    assert page.is_disabled("#button-pause") and page.is_disabled("#button-faster")  # (nothing left to pause)
    colour = page.eval_on_selector("#status", "element => getComputedStyle(element).backgroundColor")
    page.screenshot(path=str(tmp_path / "ended.png"))
    if os.environ.get("SB3PS_END_SCREENSHOT"):
        shutil.copy(tmp_path / "ended.png", os.environ["SB3PS_END_SCREENSHOT"])
    page.evaluate("() => document.getElementById('status').className = 'status disconnected'")
    assert page.eval_on_selector("#status", "element => getComputedStyle(element).backgroundColor") != colour


def test_cartpole_page_says_the_arrows_mean_right_and_wrong(page, tmp_path):
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_policy_shaping import PolicyShapingDQN

    env = make_vec_env("CartPole-v1", n_envs=1, seed=0, env_kwargs={"render_mode": "rgb_array"})
    model = PolicyShapingDQN("MlpPolicy", env, learning_starts=30, buffer_size=1000, seed=0)
    callback = HumanFeedbackCallback(fps=30, feedback_stop=80)
    training = Training(model, callback, steps=100)
    page.goto(training.url)
    wait_until_step_passes(page, 3)
    assert "pole upright" in text(page, "task")
    assert page.is_visible("#directional-note") and "not the directions left and" in text(page, "directional-note")
    assert {text(page, "action")} <= {"push left", "push right"}
    page.keyboard.press("o")
    assert "pole angle" in text(page, "observation")
    page.screenshot(path=str(tmp_path / "cartpole.png"))
    if os.environ.get("SB3PS_CARTPOLE_SCREENSHOT"):
        shutil.copy(tmp_path / "cartpole.png", os.environ["SB3PS_CARTPOLE_SCREENSHOT"])
    training.join()
    assert gym.spec("CartPole-v1").id == "CartPole-v1"


def test_a_refused_page_says_why_and_stops_trying(page):
    model = small_model(feedback_stop=60)
    callback = HumanFeedbackCallback(fps=100, feedback_stop=60)
    training = Training(model, callback, steps=80)  # (it waits for a page that may teach)
    page.goto(training.url + "&trainer=" + "x" * 80)  # (a trainer name of more than 64 characters)
    wait_for_text(page, "status", "refused")
    assert "trainer name is refused" in text(page, "message") and "stopped trying" in text(page, "message")
    time.sleep(1.5)
    assert text(page, "status") == "refused" and page.is_disabled("#button-right")  # (no retry loop)
    assert callback.server.n_viewers == 0
    other = page.context.new_page()  # a page with the right address lets the training go on
    other.goto(training.url)
    training.join()
    other.close()
