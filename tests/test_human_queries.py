"""The agent asks: the teaching page marks the frames of the steps the query schedule selects (in Chromium, and over
the websocket), counts the queries within the budget, and refuses bad query settings before training."""

import json
import os
import shutil
import threading

import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from websockets.sync.client import connect

from sb3_policy_shaping import PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.human import HumanFeedbackCallback

from .test_human_page import text, wait_for_text
from .test_human_server import Training, origin, server_threads, small_model, ws_url

#: Records, in the page, the step shown and whether the marker is up, every time either changes (a frame is handled
#: in one go after its image has loaded, so each record is one frame's)
WATCH_FRAMES = """
window.__frames = [];
new MutationObserver(() => {
    const step = document.getElementById("step"), asks = document.getElementById("asks");
    if (!step || !asks) return;
    const record = [step.textContent, !asks.hidden, document.getElementById("frame-box").classList.contains("asked")];
    const last = window.__frames[window.__frames.length - 1];
    if (!last || last[0] !== record[0] || last[1] !== record[1]) window.__frames.push(record);
}).observe(document, {subtree: true, childList: true, characterData: true, attributes: true});
"""


def record_selections(monkeypatch, schedule, model=None):
    """Wrap ``schedule.select``: returns the list of (timesteps, scores, asked, model's scores then) of every call."""
    calls = []
    select = schedule.select

    def recording_select(timesteps, scores=None):
        now = None if model is None else model.query_scores()
        asked = select(timesteps, scores)
        calls.append((np.asarray(timesteps).copy(), None if scores is None else np.asarray(scores).copy(), asked.copy(), now))
        return asked

    monkeypatch.setattr(schedule, "select", recording_select)
    return calls


def asked_steps(calls) -> list[int]:
    return [int(step) for timesteps, _, asked, _ in calls for step in timesteps[asked]]


def seen_frames(page, feedback_stop: int) -> dict[int, tuple[bool, bool]]:
    """Step -> (marker shown, frame outlined) of each feedback frame the page showed."""
    seen: dict[int, tuple[bool, bool]] = {}
    for step, marked, outlined in page.evaluate("() => window.__frames"):
        if step.strip().isdigit() and int(step) < feedback_stop:
            seen[int(step)] = (marked, outlined)
    return seen


def test_bad_query_settings_are_refused_before_training():
    with pytest.raises(ValueError, match=r"budget: give the query strategy too"):
        HumanFeedbackCallback(budget=10)
    with pytest.raises(ValueError, match=r"query must be one of 'every_step', 'random', 'uncertainty', got 'often'"):
        HumanFeedbackCallback(query="often", budget=10)
    with pytest.raises(ValueError, match=r"budget: query='random' needs a budget"):
        HumanFeedbackCallback(query="random")
    with pytest.raises(ValueError, match=r"budget must be an integer >= 1"):
        HumanFeedbackCallback(query="random", budget=0)
    with pytest.raises(ValueError, match=r"budget must be at most the feedback period \(feedback_stop = 50 steps\), got 60"):
        HumanFeedbackCallback(query="random", budget=60, feedback_stop=50)
    HumanFeedbackCallback(query="every_step")  # (no budget: every step, the default)
    HumanFeedbackCallback(query="uncertainty", budget=50, feedback_stop=50)
    # An algorithm without an ensemble cannot ask by uncertainty: refused when learn() starts, before any step
    model = small_model(TamerDQN)
    callback = HumanFeedbackCallback(query="uncertainty", budget=5, feedback_stop=50, wait_for_viewer=False)
    with pytest.raises(ValueError, match="query: TamerDQN has no feedback ensemble"):
        model.learn(100, callback=callback)
    assert model.num_timesteps == 0 and callback.server is None and not server_threads()


def test_random_queries_are_marked_on_the_page_within_the_budget(page, monkeypatch, tmp_path):
    budget, feedback_stop = 8, 80
    model = small_model(feedback_stop=feedback_stop, feedback_query="random", feedback_budget=budget)
    calls = record_selections(monkeypatch, model.query_schedule)
    callback = HumanFeedbackCallback(fps=40, feedback_stop=feedback_stop, reaction_time=0)

    held, release = threading.Event(), threading.Event()

    class HoldTheFirstQuery(BaseCallback):
        """Holds training on the first step asked about: its frame stays on screen."""

        def _on_step(self) -> bool:
            if not held.is_set() and calls and calls[-1][2].any():
                held.step = int(calls[-1][0][0])
                held.set()
                release.wait(30)
            return True

    training = Training(model, callback, steps=100, others=[HoldTheFirstQuery()])
    page.add_init_script(WATCH_FRAMES)
    page.goto(training.url)
    try:
        assert held.wait(30), "no step was asked about"
        step = held.step
        page.wait_for_function("(step) => document.getElementById('step').textContent === String(step)", arg=step)
        # The marker: text, on the frame, while the frame of the step asked about is shown
        assert page.is_visible("#asks")
        assert page.get_attribute("#asks", "role") == "alert"
        marker = text(page, "asks")
        assert "The agent asks" in marker and "is this action right?" in marker
        assert f"at step {step}" in marker and f"query 1 of {budget}" in marker
        assert text(page, "action") in marker  # the action's name
        assert "asked" in page.get_attribute("#frame-box", "class")
        assert page.is_visible("#queries-row") and text(page, "queries") == "1"
        assert page.is_visible("#budget-row") and text(page, "budget-left") == f"{budget - 1} of {budget}"
        # The marker is big and stands out from the dark page (a bright background, dark text)
        box = page.locator("#asks").bounding_box()
        frame_box = page.locator("#frame-box").bounding_box()
        assert box["width"] >= 0.9 * frame_box["width"] and box["height"] >= 40
        colors = page.evaluate("() => [getComputedStyle(document.getElementById('asks')).backgroundColor, "
                               "getComputedStyle(document.getElementById('asks')).color]")  # fmt: skip
        assert colors == ["rgb(255, 210, 63)", "rgb(26, 20, 0)"]
        # (make figures sets SB3PS_ASKS_SCREENSHOT: the screenshot of the docs)
        page.screenshot(path=str(tmp_path / "teach_page_asks.png"))
        if os.environ.get("SB3PS_ASKS_SCREENSHOT"):
            shutil.copy(tmp_path / "teach_page_asks.png", os.environ["SB3PS_ASKS_SCREENSHOT"])
    finally:
        release.set()
    training.join()
    wait_for_text(page, "status", "training ended")  # (the page has handled every message: "end" is the last)

    schedule = callback.query_schedule
    assert schedule is model.query_schedule  # the model's queries (same strategy, budget and period)
    # Only environment 0's step, one at a time, every feedback step (a page was connected all along)
    assert [timesteps.tolist() for timesteps, _, _, _ in calls] == [[step] for step in range(feedback_stop)]
    asked = asked_steps(calls)
    assert len(asked) == schedule.queries <= budget and schedule.budget_left == budget - len(asked)
    assert len(asked) >= 2  # (the seed's 8 random steps of 80: all of them, here)
    seen = seen_frames(page, feedback_stop)
    marked = {step for step, (shown, outlined) in seen.items() if shown}
    assert all(shown == outlined for shown, outlined in seen.values())
    assert marked == set(asked) & set(seen)  # the frames of the steps asked about are marked, no other
    assert len(marked) <= budget and step in marked
    assert len(set(asked) - set(seen)) <= 1, (asked, sorted(seen))  # (a frame replaced before it went out: rare)
    assert len(seen) - len(marked) >= 40  # most frames were not asked about, and show no marker
    # The page's numbers and the logger's
    assert text(page, "queries") == str(len(asked)) and text(page, "budget-left") == f"{budget - len(asked)} of {budget}"
    assert page.is_hidden("#asks")  # (training ended)
    logged = model.logger.name_to_value
    assert logged["feedback/queries"] == len(asked) and logged["feedback/budget_left"] == budget - len(asked)


def test_every_step_by_default_shows_no_marker(page):
    model = small_model(feedback_stop=40)
    callback = HumanFeedbackCallback(fps=60, feedback_stop=40)
    training = Training(model, callback, steps=50)
    page.add_init_script(WATCH_FRAMES)
    page.goto(training.url)
    training.join()
    wait_for_text(page, "status", "training ended")  # (the page has handled every message)
    seen = seen_frames(page, 40)
    assert len(seen) >= 30
    assert not any(shown or outlined for shown, outlined in seen.values())
    assert page.is_hidden("#asks") and page.is_hidden("#queries-row") and page.is_hidden("#budget-row")
    # Every step shown is open, and counted as a query (as TeacherFeedbackCallback counts them), with no budget
    assert callback.marks_queries is False and callback.query_schedule.queries == 40
    assert model.logger.name_to_value["feedback/queries"] == 40
    assert "feedback/budget_left" not in model.logger.name_to_value


def read_until_the_end(websocket) -> list[dict]:
    """Every message until the server closes the socket at the end of ``learn()``."""
    return [json.loads(raw) for raw in websocket]


def test_the_callbacks_own_budget_asks_the_first_steps_and_a_continued_run_goes_on_spending_it():
    model = small_model(TamerDQN, feedback_stop=40)
    # (fps=25: the test wants every frame, and the server drops a frame the page has not received when the next one
    # comes, which a loaded machine could make happen at a high rate)
    callback = HumanFeedbackCallback(fps=25, feedback_stop=40, reaction_time=0, query="every_step", budget=15)
    training = Training(model, callback, steps=12)  # (SB3 steps 4 at a time: train_freq)
    with connect(ws_url(training.server), origin=origin(training.server)) as websocket:
        frames = [message for message in read_until_the_end(websocket) if message["type"] == "frame"]
    training.join()
    assert [frame["step"] for frame in frames] == list(range(12)) and all(frame["asks"] for frame in frames)
    assert [frame["queries"] for frame in frames] == list(range(1, 13))
    assert frames[-1]["budget_left"] == 3 and frames[-1]["marks_queries"] and frames[-1]["query"] == "every_step"
    assert model.query_schedule.queries == 0  # (not the model's schedule: the callback has its own)

    # learn(reset_num_timesteps=False): the same schedule goes on, 3 queries are left (a label on any frame is taken)
    thread = threading.Thread(target=model.learn, args=(20,), kwargs={"callback": callback, "reset_num_timesteps": False})
    thread.start()
    try:
        while callback.url is None:
            assert thread.is_alive()
            threading.Event().wait(0.02)
        server = callback.server
        with connect(ws_url(server), origin=origin(server)) as websocket:
            messages = []
            for raw in websocket:  # (until the server closes the socket at the end of learn())
                messages.append(json.loads(raw))
                # (step 18: not asked about, labelled anyway; 13 steps before the end, for the label to get in)
                if messages[-1]["type"] == "frame" and messages[-1]["step"] == 18:
                    action = messages[-1]["action"]
                    websocket.send(json.dumps({"type": "label", "step": 18, "label": 1, "action": action}))
    finally:
        thread.join(30)
    assert not thread.is_alive()
    assert [message["step"] for message in messages if message["type"] == "ack"] == [18]
    frames = [message for message in messages if message["type"] == "frame"]
    assert [frame["step"] for frame in frames] == list(range(12, 32))
    assert [frame["step"] for frame in frames if frame["asks"]] == [12, 13, 14]
    assert callback.query_schedule.budget_left == 0 and frames[-1]["budget_left"] == 0
    assert model.feedback_buffer.timesteps[: len(model.feedback_buffer)].tolist() == [18]


def test_uncertainty_queries_ask_about_env_0_with_its_score(monkeypatch):
    """Two environments: the page shows environment 0, the schedule is asked about its steps only, with its score."""
    env = make_vec_env("DiscreteSparseReacher-v0", n_envs=2, seed=0, env_kwargs={"render_mode": "rgb_array"})
    model = PolicyShapingDQN(
        "MlpPolicy", env, learning_starts=0, buffer_size=1000, seed=0, feedback_stop=120,
        feedback_query="uncertainty", feedback_budget=6,
    )  # fmt: skip
    # A few labels, so that the ensemble has trained and acting computes its heads' disagreement
    observations = np.stack([model.observation_space.sample() for _ in range(64)])
    model.feedback_buffer.add(observations, np.arange(64) % 5, (np.arange(64) % 2).astype(np.float32), np.arange(64))
    model.train_feedback()
    calls = record_selections(monkeypatch, model.query_schedule, model)
    callback = HumanFeedbackCallback(fps=50, feedback_stop=120, reaction_time=0)  # (frames asked about must arrive)
    training = Training(model, callback, steps=120)
    with connect(ws_url(training.server), origin=origin(training.server)) as websocket:
        frames = [message for message in read_until_the_end(websocket) if message["type"] == "frame"]
    training.join()
    # Every step of environment 0 (even time steps) in the feedback period, alone, with its own score
    assert [timesteps.tolist() for timesteps, _, _, _ in calls] == [[step] for step in range(0, 120, 2)]
    with_scores = [(scores, now) for _, scores, _, now in calls if scores is not None]
    assert len(with_scores) == len(calls)
    for scores, now in with_scores:
        assert scores.shape == (1,) and len(now) == 2 and scores[0] == now[0]
    asked = asked_steps(calls)
    assert 1 <= len(asked) <= 6 and callback.query_schedule.queries == len(asked)
    feedback_frames = [frame for frame in frames if frame["action"] is not None]
    # (a frame a page has not received yet is dropped for the next one: on a loaded machine some never arrive)
    assert all(frame["asks"] == (frame["step"] in asked) for frame in feedback_frames)
    assert any(frame["asks"] for frame in feedback_frames)
    assert all(frame["asks"] is False for frame in frames if frame["action"] is None)  # (progress after feedback)
