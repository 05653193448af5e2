"""Credit over time: the reaction-time densities, the weighted labels they give, the losses that read the weights,
the page's presses credited to the frames before them (live and replayed from the log), and the fitted reaction time."""

import json

import numpy as np
import pytest
import torch as th
from scipy import stats
from websockets.sync.client import connect

from sb3_policy_shaping import TamerDQN
from sb3_policy_shaping.common.feedback_buffer import FeedbackBuffer, relative_weights
from sb3_policy_shaping.human import FeedbackLog, HumanFeedbackCallback
from sb3_policy_shaping.human.credit import (
    MIN_CREDIT_WEIGHT,
    CallableDensity,
    GammaDensity,
    PointDensity,
    UniformDensity,
    credited_frames,
    fit_shift,
    label_agreement,
    make_density,
)
from tests.test_human_server import Training, origin, receive, small_model, ws_url


def frame_intervals(n: int, fps: float, offset: float = 0.0) -> np.ndarray:
    """``n`` frames of ``1 / fps`` s each, the newest on screen at the press (``offset`` s after it appeared)."""
    appeared = offset + np.arange(n) / fps
    return np.stack([appeared, np.where(np.arange(n) > 0, appeared - 1.0 / fps, 0.0)], axis=1)


@pytest.mark.parametrize(
    "density, cdf",
    [
        (GammaDensity(), stats.gamma(2.0, scale=0.28).cdf),
        (GammaDensity(3.0, 0.1, location=0.2), stats.gamma(3.0, loc=0.2, scale=0.1).cdf),
        (UniformDensity(), stats.uniform(0.2, 0.4).cdf),
    ],
)
def test_a_frame_weighs_the_probability_that_the_press_was_about_it(density, cdf):
    intervals = frame_intervals(200, fps=20)
    weights = density.weights(intervals)
    np.testing.assert_allclose(weights, cdf(intervals[:, 0]) - cdf(intervals[:, 1]), atol=1e-9)
    assert weights.sum() == pytest.approx(1.0, abs=1e-6)  # (the frames cover the whole density)
    assert density.median == pytest.approx(stats.rv_continuous.median(density_scipy(density)), rel=1e-6)
    assert cdf(density.window) >= 0.999 - 1e-9


def density_scipy(density):
    if isinstance(density, GammaDensity):
        return stats.gamma(density.shape, loc=density.location, scale=density.scale)
    return stats.uniform(density.low, density.high - density.low)


def test_point_credits_the_frame_on_screen_reaction_time_before_the_press():
    intervals = frame_intervals(10, fps=10, offset=0.01)  # frames of 0.1 s: [0.01, 0], [0.11, 0.01], [0.21, 0.11], ...
    assert PointDensity(0.25).weights(intervals).tolist() == [0, 0, 0, 1, 0, 0, 0, 0, 0, 0]
    assert PointDensity(0.0).weights(intervals).tolist() == [1] + [0] * 9  # (the frame on screen)
    kept, weights = credited_frames(PointDensity(0.25), intervals)
    assert kept.tolist() == [3] and weights.tolist() == [1.0]


def test_credited_frames_drop_the_small_weights_and_a_callable_density_integrates():
    intervals = frame_intervals(100, fps=20)
    kept, weights = credited_frames(GammaDensity(), intervals)
    all_weights = GammaDensity().weights(intervals)
    assert (weights >= MIN_CREDIT_WEIGHT).all() and (np.delete(all_weights, kept) < MIN_CREDIT_WEIGHT).all()
    gamma = stats.gamma(2.0, scale=0.28)
    by_callable = CallableDensity(gamma.pdf, window=4.0)
    np.testing.assert_allclose(by_callable.weights(intervals), all_weights, atol=2e-4)
    assert by_callable.median == pytest.approx(gamma.median(), abs=2e-3)
    assert make_density(gamma.pdf, window=4.0).weights(intervals) == pytest.approx(all_weights, abs=2e-4)


@pytest.mark.parametrize(
    "credit, parameters, error",
    [
        ("normal", {}, "credit must be one of"),
        (3, {}, "credit must be one of"),
        ("gamma", {"shape": 0.0}, "credit shape must be > 0"),
        ("gamma", {"scale": -1.0}, "credit scale must be > 0"),
        ("gamma", {"mean": 1.0}, r"credit_parameters: 'gamma' takes \['shape', 'scale', 'location'\]"),
        ("uniform", {"low": 0.6, "high": 0.2}, "low < high"),
        ("point", {"low": 0.1}, "credit_parameters: 'point' takes"),
        (lambda delays: -delays, {}, "finite values >= 0"),
        (lambda delays: delays, {"window": 0.0}, "credit window must be in"),
    ],
)
def test_bad_credit_is_refused_naming_the_parameter(credit, parameters, error):
    with pytest.raises(ValueError, match=error):
        make_density(credit, **parameters)
    with pytest.raises(ValueError, match=error):
        HumanFeedbackCallback(credit=credit, credit_parameters=parameters)


def test_the_buffer_keeps_weights_and_the_losses_weigh_the_labels(tmp_path):
    model = small_model()
    buffer = model.feedback_buffer
    observations = np.zeros((3, *model.observation_space.shape), dtype=np.float32)
    buffer.add(observations[:2], np.array([1, 2]), np.array([1, 0]), 5, "ann", weights=np.array([0.5, 0.25]))
    buffer.add(observations[2:], np.array([3]), np.array([1]), 6, "bob")
    assert buffer.weights[:3].tolist() == [0.5, 0.25, 1.0]
    with pytest.raises(ValueError, match=r"weights must be in \(0, 1\]"):
        buffer.add(observations[:1], np.array([0]), np.array([1]), 7, weights=np.array([0.0]))
    with pytest.raises(ValueError, match="weights: got 2 weights for 1 labels"):
        buffer.add(observations[:1], np.array([0]), np.array([1]), 7, weights=np.array([0.5, 0.5]))
    samples = buffer._get_samples(np.array([0, 1, 2]))
    assert samples.weights.tolist() == [0.5, 0.25, 1.0]
    # A label given again takes its new weight; the same label given again keeps the larger weight; no weight given,
    # the label keeps its own
    buffer.relabel(0, 0, weight=1.0)
    buffer.relabel(2, 1, weight=0.75)
    buffer.relabel(1, 0, weight=0.5)
    buffer.relabel(1, 1)
    assert buffer.weights[:3].tolist() == [1.0, 0.5, 1.0] and buffer.labels[:3].tolist() == [0, 1, 1]
    for weight in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"weight must be in \(0, 1\]"):
            buffer.relabel(0, 1, weight=weight)
    buffer.relabel(0, 1, weight=0.5)
    buffer.relabel(1, 0, weight=0.25)
    buffer.relabel(2, 1, weight=1.0)
    # The weighted loss is the weighted mean of the labels' losses: a label of weight w counts as w of a label
    loss, _ = model._feedback_loss(samples)
    single = [model._feedback_loss(buffer._get_samples(np.array([index])))[0].item() for index in range(3)]
    expected = np.average(single, weights=[0.5, 0.25, 1.0])
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    assert abs(loss.item() - np.mean(single)) > max(1e-5, 10 * abs(loss.item() - expected))  # (not the plain mean)
    # The same for DQN-TAMER's squared error on H
    tamer = small_model(TamerDQN)
    tamer.feedback_buffer = buffer
    tamer_loss, _ = tamer._feedback_loss(samples)
    tamer_single = [tamer._feedback_loss(buffer._get_samples(np.array([index])))[0].item() for index in range(3)]
    assert tamer_loss.item() == pytest.approx(np.average(tamer_single, weights=[0.5, 0.25, 1.0]), rel=1e-5)
    # Saved and loaded with the model; a buffer of weights 1 samples no weights (the paper's loss, unchanged)
    model.save_feedback_buffer(tmp_path / "buffer.pkl")
    model.load_feedback_buffer(tmp_path / "buffer.pkl")
    assert model.feedback_buffer.weights[:3].tolist() == [0.5, 0.25, 1.0]
    plain = FeedbackBuffer(model.observation_space, model.action_space)
    plain.add(observations, np.array([1, 2, 3]), np.array([1, 0, 1]), 5)
    assert plain.sample(4).weights is None and relative_weights(None) is None
    relabelled = FeedbackBuffer(model.observation_space, model.action_space)
    relabelled.add(observations, np.array([1, 2, 3]), np.array([1, 0, 1]), 5)
    relabelled.relabel(1, 1, weight=0.5)  # (a weight below 1 given again: the samples carry weights from then on)
    assert relabelled.sample(64).weights is not None
    state = plain.__dict__.copy()
    del state["weights"], state["_all_weights_one"]  # (a buffer saved before labels had weights)
    old = FeedbackBuffer.__new__(FeedbackBuffer)
    old.__setstate__(state)
    assert old.weights.tolist() == [1.0] * len(old.actions) and old.sample(2).weights is None
    assert th.equal(relative_weights(th.tensor([1.0, 3.0])), th.tensor([0.5, 1.5]))


def press(websocket, frames, kind="label", **fields):
    """A key press as the page sends it: the frame on screen and the frames shown before it."""
    on_screen = frames[-1]
    times = {}
    for position, frame in enumerate(frames):  # (the newest on screen: 0 s before the press; 50 ms per frame)
        times[frame["step"]] = (0.05 * (len(frames) - position), 0.05 * (len(frames) - position - 1))
    message = {
        "type": kind,
        "step": on_screen["step"],
        "frames": [[step, *times[step]] for step in times],
        "pressed_at": 100.0,
        **fields,
    }
    if kind == "label":
        message["action"] = on_screen["action"]
    websocket.send(json.dumps(message))


def test_a_press_is_credited_to_the_frames_before_it_live_and_replayed(tmp_path):
    model = small_model()
    log = tmp_path / "log.jsonl"
    density = UniformDensity(0.1, 0.2)  # (two frames of 50 ms: the 3rd and 4th before the press, half each)
    callback = HumanFeedbackCallback(fps=100, feedback_stop=300, credit=density, trainer="ann", feedback_log=log)
    training = Training(model, callback, steps=400)
    server = training.server
    with connect(ws_url(server), origin=origin(server)) as websocket:
        hello = receive(websocket, "hello")
        assert hello["credit"]["credit"] == "uniform" and hello["credit_window"] >= 0.2
        frames = [receive(websocket, "frame") for _ in range(6)]
        websocket.send(json.dumps({"type": "pause"}))
        while not receive(websocket, "state")["paused"]:
            pass
        press(websocket, frames, label=1)
        ack = receive(websocket, "ack")
        # Frames 6 to 1 before the press (newest last) appeared 0.05..0.30 s before it: [0.1, 0.2] covers two of them
        credited = dict(ack["credited"])
        assert credited == {frames[-3]["step"]: 0.5, frames[-4]["step"]: 0.5}
        press(websocket, frames, kind="advice", action=(frames[-3]["action"] + 1) % 5)
        receive(websocket, "ack")
        press(websocket, frames[:1], label=0)  # (only one frame named, 0.05 s before: nothing in [0.1, 0.2])
        assert "no frame" in receive(websocket, "error")["message"]
        websocket.send(json.dumps({"type": "resume"}))
        for _ in websocket:
            pass
    training.join()
    buffer = model.feedback_buffer
    n = len(buffer)
    shown = {frame["step"]: frame for frame in frames}
    live = sorted(
        (int(buffer.timesteps[i]), int(buffer.actions[i]), float(buffer.labels[i]), float(buffer.weights[i])) for i in range(n)
    )
    expected = []
    for step in (frames[-3]["step"], frames[-4]["step"]):
        taken, advised = shown[step]["action"], (frames[-3]["action"] + 1) % 5
        expected.append((step, taken, 1.0, 0.5))  # the critique: the action taken was right
        # The advice: the named action right, each other action wrong at half the frame's weight (AdviceTeacher's rule)
        expected.extend((step, action, float(action == advised), 0.5 if action == advised else 0.25) for action in range(5))
    # The advice's "the action taken was wrong" about a step the critique called right replaces its label (the last
    # wins), with its weight
    last = {(step, action): (step, action, label, weight) for step, action, label, weight in expected}
    assert live == sorted(last.values())
    for index in range(n):
        np.testing.assert_allclose(buffer.observations[index], shown[int(buffer.timesteps[index])]["observation"], rtol=1e-6)
    # The log holds each press once, with the frames it was credited to; replayed, it gives the same weighted labels
    records = list(FeedbackLog(log).records())
    assert len(records) == 2 and [record["kind"] for record in records] == ["critique", "advice"]
    assert sorted(frame["weight"] for frame in records[0]["credit"]) == [0.5, 0.5]
    rebuilt = FeedbackLog(log).to_buffer(model.observation_space, model.action_space)
    replayed = sorted(
        (int(rebuilt.timesteps[i]), int(rebuilt.actions[i]), float(rebuilt.labels[i]), float(rebuilt.weights[i]))
        for i in range(len(rebuilt))
    )
    assert replayed == live
    np.testing.assert_allclose(np.sort(rebuilt.observations[: len(rebuilt)], axis=0), np.sort(buffer.observations[:n], axis=0))
    assert FeedbackLog(log).summary()["presses"] == 2


def synthetic_presses(true_delay: float, sd: float, n_frames: int = 2400, fps: float = 20.0, seed: int = 0):
    """A person who judges every frame of a random walk (optimal action: the quadrant), pressing ``true_delay`` +- sd
    seconds after it appeared: the presses' frames as ``fit_shift`` reads them."""
    rng = np.random.default_rng(seed)
    state = np.cumsum(rng.normal(0, 0.1, (n_frames, 2)), axis=0)
    state = np.mod(state + 2, 4) - 2
    optimal = (state[:, 0] > 0) * 2 + (state[:, 1] > 0)
    taken = np.where(rng.random(n_frames) < 0.4, optimal, rng.integers(0, 4, n_frames))
    times = np.arange(n_frames) / fps
    judged = np.arange(0, n_frames - 60)
    presses = times[judged] + np.maximum(0.05, rng.normal(true_delay, sd, len(judged)))
    width = 50
    intervals = np.full((len(judged), width, 2), -1.0)
    observations = np.zeros((len(judged), width, 2))
    actions = np.zeros((len(judged), width), dtype=np.int64)
    steps = np.zeros((len(judged), width), dtype=np.int64)
    for row, pressed in enumerate(presses):
        shown = np.flatnonzero(times <= pressed)[-width:]
        intervals[row, : len(shown)] = np.stack([pressed - times[shown], np.maximum(pressed - times[shown] - 1 / fps, 0)], 1)
        observations[row, : len(shown)], actions[row, : len(shown)], steps[row, : len(shown)] = (
            state[shown],
            taken[shown],
            shown,
        )
    labels = (taken[judged] == optimal[judged]).astype(np.int64)
    return intervals[-1000:], observations[-1000:], actions[-1000:], steps[-1000:], labels[-1000:]


@pytest.mark.parametrize("true_delay", [0.3, 0.55])
def test_the_fitted_reaction_time_finds_a_consistent_persons_delay(true_delay):
    data = synthetic_presses(true_delay, sd=0.02)
    shift, agreement = fit_shift(PointDensity(0.2), *data)
    # (point credit picks the frame on screen reaction_time before the press: up to one frame earlier than the delay)
    assert true_delay - 0.075 <= 0.2 + shift <= true_delay + 0.01 and agreement > 0.2
    # Labels shuffled against the frames agree no more than chance: the density as given stays
    intervals, observations, actions, steps, labels = data
    shuffled = np.random.default_rng(1).permutation(labels)
    assert label_agreement(observations[:, 0], actions[:, 0], shuffled, steps[:, 0], np.ones(len(labels), bool))[0] < 0.05
    assert fit_shift(PointDensity(0.2), intervals, observations, actions, steps, shuffled)[0] == 0.0


def test_the_callback_fits_a_trainers_reaction_time_from_the_pages_presses():
    from sb3_policy_shaping.human.credit import MIN_PRESSES_TO_FIT
    from sb3_policy_shaping.human.server import LabelEvent

    model = small_model()
    callback = HumanFeedbackCallback(fps=20, feedback_stop=5000, credit="point", reaction_time=0.2, fit_reaction_time=True)
    model._setup_learn(5000, callback)  # (the callback's ring and logger, without a server)
    callback.init_callback(model)
    intervals, observations, actions, steps, labels = synthetic_presses(0.45, sd=0.02, n_frames=4 * MIN_PRESSES_TO_FIT)
    callback.recent_steps = _ring_of(model, observations, actions, steps)
    for row in range(len(labels)):
        named = intervals[row, :, 0] >= 0
        frames = tuple(
            (int(steps[row, k]), float(intervals[row, k, 0]), float(intervals[row, k, 1]), int(actions[row, k]))
            for k in np.flatnonzero(named)
        )
        event = LabelEvent(
            0, "ann", int(steps[row, named][-1]), int(actions[row, 0]), int(labels[row]), "critique", None, None, frames
        )
        callback._remember_for_fit(event)
    assert 0.37 <= callback.density_of("ann").median <= 0.46  # (was 0.2)
    assert callback.density_of("bob").median == 0.2  # (another trainer keeps the density as given)


def _ring_of(model, observations, actions, steps):
    """A ring of recent steps holding the synthetic frames (their 2-D state in a Reacher-sized observation)."""
    from sb3_policy_shaping.common.recent_steps import RecentSteps

    ring = RecentSteps(model.observation_space, 10_000)
    by_step = {}
    for row in range(len(steps)):
        for k in range(steps.shape[1]):
            by_step[int(steps[row, k])] = (observations[row, k], int(actions[row, k]))
    for step in sorted(by_step):
        observation = np.zeros((1, *model.observation_space.shape), dtype=np.float32)
        observation[0, :2] = by_step[step][0]
        ring.record(step, observation, np.array([by_step[step][1]]))
    return ring
