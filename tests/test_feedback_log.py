"""Recorded teaching: the JSON-lines log of labels, written as they come and read back."""

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from gymnasium import spaces

from sb3_policy_shaping.human.feedback_log import FeedbackLog, FeedbackLogWriter, make_record

from .conftest import cli_error

BOX = spaces.Box(-10, 10, shape=(3,), dtype=np.float32)


def write_log(path, n=6):
    with FeedbackLogWriter(path) as writer:
        for i in range(n):
            writer.write(
                make_record(
                    timestep=10 + i,
                    action=i % 3,
                    label=i % 2,
                    observation=np.array([i, -i, 0.5], dtype=np.float32),
                    kind="advice" if i == 5 else "critique",
                    trainer="ann" if i < 4 else "bob",
                    shown_at=100.0 + 2 * i,
                    pressed_at=100.25 + 2 * i,
                )
            )
    return path


def test_records_are_written_line_by_line_and_read_back(tmp_path):
    path = write_log(tmp_path / "log.jsonl")
    lines = path.read_text().splitlines()
    assert len(lines) == 6 and json.loads(lines[2])["timestep"] == 12
    records = list(FeedbackLog(path).records())
    assert [r["trainer"] for r in records] == ["ann"] * 4 + ["bob"] * 2
    assert records[5]["kind"] == "advice" and records[3]["observation"] == [3.0, -3.0, 0.5]


def test_each_record_is_on_disk_as_soon_as_it_is_written(tmp_path):
    path = tmp_path / "log.jsonl"
    writer = FeedbackLogWriter(path)
    writer.write(make_record(0, 1, 1, np.zeros(3)))
    # Another process reads it while the writer is still open (nothing waits in a buffer)
    code = f"import json; print(json.loads(open({str(path)!r}).readline())['action'])"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "1"
    writer.close()
    # A log is continued, never truncated
    with FeedbackLogWriter(path) as again:
        again.write(make_record(1, 0, 0, np.zeros(3)))
    assert len(list(FeedbackLog(path).records())) == 2


def test_a_line_cut_short_by_a_crash_is_skipped_other_bad_lines_are_errors(tmp_path):
    path = write_log(tmp_path / "log.jsonl", n=3)
    with path.open("a") as file:
        file.write('{"timestep": 13, "act')  # the process died while writing
    assert len(list(FeedbackLog(path).records())) == 3
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0], "not json", lines[1]]) + "\n")
    with pytest.raises(ValueError, match=":2: not a JSON line"):
        list(FeedbackLog(path).records())
    path.write_text(json.dumps({"timestep": 1}) + "\n")
    with pytest.raises(ValueError, match="lacks"):
        list(FeedbackLog(path).records())
    record = json.loads(lines[0])
    for field, value, problem in [
        ("label", True, "label must be 0 or 1, got true"),
        ("action", -1, "action must be an integer >= 0, got -1"),
        ("timestep", 1.5, "timestep must be an integer >= 0, got 1.5"),
        ("trainer", 7, "trainer must be a string, got 7"),
        ("pressed_at", "soon", "pressed_at must be a number of seconds or null"),
        ("observation", 3, "observation must be a list or an object, got 3"),
        ("others_weight", 1.5, "others_weight must be in [0, 1], got 1.5"),
        ("others_weight", 0.5, "n_actions must be an integer above the action (0), got null"),
    ]:
        path.write_text(json.dumps({**record, field: value}) + "\n")
        with pytest.raises(ValueError, match=f":1: {re.escape(problem)}"):
            list(FeedbackLog(path).records())


def advice_record(timestep, action, taken, **fields):
    record = make_record(timestep, action, 1, np.zeros(3, dtype=np.float32), kind="advice")
    record["credit"] = [{"timestep": timestep, "taken": taken, "weight": 0.8, "observation": [0.0, 0.0, 0.0]}]
    return {**record, **fields}


def test_advice_is_rebuilt_as_it_was_stored(tmp_path):
    """A digit press's record says how its other actions were labelled; a log from before that keeps its old rule."""
    path = tmp_path / "log.jsonl"
    with FeedbackLogWriter(path) as writer:
        writer.write(advice_record(1, 2, taken=0, others_weight=0.5, n_actions=4))  # (AdviceTeacher's rule)
        writer.write(advice_record(2, 2, taken=0))  # (an older log: the action taken labelled 0 at the frame's weight)
        writer.write(advice_record(3, 1, taken=0, others_weight=0.0, n_actions=4))  # (0: only the named action)
    buffer = FeedbackLog(path).to_buffer(BOX, spaces.Discrete(4), device="cpu")
    rows = [
        (int(t), int(a), float(y), round(float(w), 6))
        for t, a, y, w in zip(buffer.timesteps, buffer.actions, buffer.labels, buffer.weights)
    ]
    assert rows[: len(buffer)] == [
        (1, 2, 1.0, 0.8), (1, 0, 0.0, 0.4), (1, 1, 0.0, 0.4), (1, 3, 0.0, 0.4),
        (2, 2, 1.0, 0.8), (2, 0, 0.0, 0.8),
        (3, 1, 1.0, 0.8),
    ]  # fmt: skip
    assert FeedbackLog(path).summary()["labels"] == 7
    with pytest.raises(ValueError, match="action_space"):  # (the named actions of 4 do not fit 3)
        FeedbackLog(path).to_buffer(BOX, spaces.Discrete(3))


def test_a_log_becomes_a_feedback_buffer(tmp_path):
    path = write_log(tmp_path / "log.jsonl")
    buffer = FeedbackLog(path).to_buffer(BOX, spaces.Discrete(3), device="cpu")
    assert len(buffer) == 6
    assert buffer.timesteps[:6].tolist() == list(range(10, 16))
    assert buffer.actions[:6].tolist() == [0, 1, 2, 0, 1, 2] and buffer.labels[:6].tolist() == [0, 1, 0, 1, 0, 1]
    assert np.array_equal(buffer.observations[4], [4.0, -4.0, 0.5])
    assert [buffer.trainer_of(i) for i in range(6)] == ["ann"] * 4 + ["bob"] * 2
    with pytest.raises(ValueError, match="observation_space"):
        FeedbackLog(path).to_buffer(spaces.Box(-1, 1, shape=(4,)), spaces.Discrete(3))
    with pytest.raises(ValueError, match="action_space"):
        FeedbackLog(path).to_buffer(BOX, spaces.Discrete(2))


def test_pretraining_a_new_agent_on_a_recorded_log(tmp_path):
    from sb3_policy_shaping import PolicyShapingDQN

    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", seed=0, feedback_batch_size=8)
    path = tmp_path / "log.jsonl"
    rng = np.random.default_rng(0)
    with FeedbackLogWriter(path) as writer:
        for step in range(64):  # a teacher for whom action 1 is always the right one
            action = int(rng.integers(2))
            writer.write(make_record(step, action, int(action == 1), rng.normal(size=4).astype(np.float32)))
    model.feedback_buffer = FeedbackLog(path).to_buffer(model.observation_space, model.action_space)
    for _ in range(30):
        model.train_feedback()
    obs = rng.normal(size=(16, 4)).astype(np.float32)
    log_pi_f = model.policy.feedback_log_probs(model.policy.obs_to_tensor(obs)[0])
    assert (log_pi_f[:, 1] > log_pi_f[:, 0]).all()


def test_summary(tmp_path):
    summary = FeedbackLog(write_log(tmp_path / "log.jsonl")).summary()
    assert summary["labels"] == 6 and summary["positive_rate"] == pytest.approx(0.5) and summary["advice"] == 1
    assert summary["reaction_times"] == pytest.approx([0.25] * 6)
    assert summary["labels_per_minute"] == pytest.approx(6 / (10 / 60))  # 6 presses over 10 seconds
    assert summary["trainers"] == {"ann": 4, "bob": 2} and summary["timesteps"] == (10, 15)
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    assert FeedbackLog(empty).summary()["labels"] == 0 and math.isnan(FeedbackLog(empty).summary()["positive_rate"])


def test_bad_records_and_paths(tmp_path):
    with pytest.raises(ValueError, match="label must be 0 or 1"):
        make_record(0, 0, 2, np.zeros(3))
    with pytest.raises(ValueError, match="kind must be one of"):
        make_record(0, 0, 1, np.zeros(3), kind="praise")
    with pytest.raises(FileNotFoundError, match="path: no feedback log"):
        FeedbackLog(tmp_path / "missing.jsonl")


def test_replay_feedback_command(tmp_path, capsys):
    from sb3_policy_shaping.cli import main

    path = write_log(tmp_path / "log.jsonl")
    histogram = tmp_path / "reaction.png"
    assert main(["replay-feedback", str(path), "--histogram", str(histogram)]) == 0
    out = capsys.readouterr().out
    assert "6 key presses (1 of them advice), 6 labels on 6 frames credited" in out and "positive rate 0.50" in out
    assert "key presses per minute: 36.0" in out and "ann (4), bob (2)" in out and "median 0.25 s" in out
    import matplotlib.image

    image = matplotlib.image.imread(histogram)
    assert image.shape[0] > 100 and image.std() > 0.01  # a drawn figure, not a blank one
    assert "log: path: no feedback log" in cli_error(capsys, ["replay-feedback", str(tmp_path / "missing.jsonl")])


def test_replay_feedback_names_the_first_bad_line_and_counts_those_skipped(tmp_path, capsys):
    from sb3_policy_shaping.cli import main

    path = write_log(tmp_path / "log.jsonl", n=3)
    good = path.read_text().splitlines()
    wrong = ["5", "null", json.dumps({**json.loads(good[0]), "label": "x"}), "not json at all"]
    path.write_text("\n".join([good[0], *wrong, good[1]]) + "\n")
    assert main(["replay-feedback", str(path), "--histogram", str(tmp_path / "h.png")]) == 0
    out = capsys.readouterr().out
    assert "2 labels" in out and f"4 bad lines skipped; the first: {path}:2: a record must be a JSON object, got 5" in out
    with pytest.raises(ValueError, match=r":2: a record must be a JSON object, got 5"):
        FeedbackLog(path).to_buffer(spaces.Box(-1, 1, (3,)), spaces.Discrete(2))  # training reads strictly
    nothing = tmp_path / "nothing.jsonl"
    nothing.write_text("not json\nnor this\n")
    assert main(["replay-feedback", str(nothing)]) == 1
    out = capsys.readouterr().out
    assert "0 labels" in out and f"2 bad lines skipped; the first: {nothing}:1: not a JSON line" in out


def test_a_log_cut_off_by_a_crash_is_continued_on_a_line_of_its_own(tmp_path):
    path = write_log(tmp_path / "log.jsonl", n=3)
    complete = path.read_bytes()
    with path.open("ab") as file:
        file.write(b'{"timestep":99,"env_index":0,"act')  # the crash: a record half written
    with FeedbackLogWriter(path) as writer:
        assert path.read_bytes() == complete  # the partial line is gone (it never held a complete record)
        writer.write(make_record(timestep=50, action=1, label=1, observation=np.zeros(3)))
    records = list(FeedbackLog(path).records())
    assert [r["timestep"] for r in records] == [10, 11, 12, 50]
    # A file holding only a partial line, and an empty one
    for content, expected in ((b'{"timest', b""), (b"", b"")):
        path.write_bytes(content)
        FeedbackLogWriter(path).close()
        assert path.read_bytes() == expected
