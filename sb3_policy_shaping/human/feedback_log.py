"""
Recorded teaching: every label a person (or any source) gives, one JSON line each, appended and flushed as it
comes, so that a crash loses nothing already given; read back into a ``FeedbackBuffer`` to pre-train another
agent's feedback network or to go on teaching another day.
"""

import json
import math
import os
import pathlib
import threading
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces

from sb3_policy_shaping.common.feedback_buffer import FeedbackBuffer
from sb3_policy_shaping.teachers.base import advice_labels

#: What a label is about (see ``label_key``): the step its press was credited to most, step, env, action, trainer
LabelKey = tuple[int, int, int, int, str]

#: The kinds of label: a critique of the action taken, or advice ("action k was the right one")
KINDS = ("critique", "advice")

#: The fields of a record, in the order they are written
FIELDS = (
    "timestep",
    "env_index",
    "action",
    "label",
    "kind",
    "trainer",
    "shown_at",
    "pressed_at",
    "observation",
)
#: The fields of each frame of a record's ``credit`` (a key press credited to the frames before it)
CREDIT_FIELDS = ("timestep", "taken", "weight", "observation")


def make_record(
    timestep: int,
    action: int,
    label: int,
    observation: np.ndarray | dict[str, np.ndarray],
    kind: str = "critique",
    trainer: str = "anonymous",
    env_index: int = 0,
    shown_at: float | None = None,
    pressed_at: float | None = None,
) -> dict[str, Any]:
    """
    One label as a record of the log (checked).

    :param timestep: the time step the label is about
    :param action: the action it is about
    :param label: 1 (optimal) or 0 (not optimal)
    :param observation: the observation of that step
    :param kind: "critique" or "advice"
    :param trainer: who gave it
    :param env_index: the environment of the step
    :param shown_at: wall-clock time (seconds since the epoch) the step's frame was shown
    :param pressed_at: wall-clock time the key was pressed
    """
    if label not in (0, 1):
        raise ValueError(f"label must be 0 or 1, got {label!r}")
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    obs = _observation_json(observation)
    return {
        "timestep": int(timestep),
        "env_index": int(env_index),
        "action": int(action),
        "label": int(label),
        "kind": kind,
        "trainer": str(trainer),
        "shown_at": None if shown_at is None else float(shown_at),
        "pressed_at": None if pressed_at is None else float(pressed_at),
        "observation": obs,
    }


class CreditedFrame(NamedTuple):
    """A frame a key press was credited to: its step, the action taken there, the weight, the observation."""

    timestep: int
    taken: int
    weight: float
    observation: Any


class PressEntry(NamedTuple):
    """One label a key press gives: about ``action`` at ``timestep``, with a weight (the frame's credit)."""

    timestep: int
    action: int
    label: int
    weight: float
    observation: Any


def press_entries(
    kind: str,
    action: int,
    label: int,
    frames: list[CreditedFrame],
    n_actions: int | None = None,
    others_weight: float | None = None,
) -> list[PressEntry]:
    """
    The labels one key press gives, for each frame it was credited to (each at the frame's weight): a critique labels
    the action taken at the frame; advice (action ``action`` was the right one) labels ``action`` 1 and, as
    ``AdviceTeacher``'s advice (``teachers.base.advice_labels``), each other action 0 at ``others_weight``. Without
    ``others_weight`` (logs written before it was recorded), advice labels the action taken 0 where it differs.

    :param kind: "critique" or "advice"
    :param action: the advised action (advice; ignored for a critique)
    :param label: the critique's label, 0 or 1 (advice: 1)
    :param frames: the frames the press was credited to
    :param n_actions: the number of actions (advice with ``others_weight``)
    :param others_weight: the weight of each other action's label 0 (advice), in [0, 1]
    """
    advice = None
    if kind == "advice" and others_weight is not None:
        assert n_actions is not None, "advice with others_weight needs n_actions"
        stored = advice_labels(np.array([action]), n_actions, others_weight)  # (the same for every frame)
        advice = [(int(a), int(y), float(w)) for a, y, w in zip(stored.actions, stored.labels, stored.weights)]
    entries = []
    for frame in frames:
        if kind == "critique":
            entries.append(PressEntry(frame.timestep, frame.taken, label, frame.weight, frame.observation))
        elif advice is None:
            entries.append(PressEntry(frame.timestep, action, 1, frame.weight, frame.observation))
            if frame.taken != action:
                entries.append(PressEntry(frame.timestep, frame.taken, 0, frame.weight, frame.observation))
        else:
            entries.extend(PressEntry(frame.timestep, a, y, frame.weight * w, frame.observation) for a, y, w in advice)
    return entries


def credit_record(frames: list[CreditedFrame]) -> list[dict[str, Any]]:
    """A press's ``credit`` field: each frame it was credited to, with its weight and observation."""
    return [
        {
            "timestep": int(frame.timestep),
            "taken": int(frame.taken),
            "weight": round(float(frame.weight), 6),
            "observation": _observation_json(frame.observation),
        }
        for frame in frames
    ]


def _observation_json(observation: Any) -> Any:
    if isinstance(observation, dict):
        return {key: np.asarray(value).tolist() for key, value in observation.items()}
    return np.asarray(observation).tolist()


def _is_integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_time(value: Any) -> bool:
    return value is None or (_is_number(value) and math.isfinite(value))


def label_key(timestep: int, env_index: int, action: int, trainer: str, about: int | None = None) -> LabelKey:
    """
    What a label is about: its step, environment, action and trainer, and the step its key press was credited to
    most (``about``; ``None``: ``timestep``). A second label of one key replaces the first: a person who presses
    again about the same frame changes their mind; presses about neighbouring frames, whose credit overlaps, do not
    replace each other's labels.
    """
    return (int(timestep if about is None else about), int(timestep), int(env_index), int(action), str(trainer))


def record_keys(record: dict[str, Any]) -> list[tuple[LabelKey, PressEntry]]:
    """The labels a record gives (``record_entries``), each with its key (``label_key``)."""
    return [
        (label_key(entry.timestep, record["env_index"], entry.action, record["trainer"], record["timestep"]), entry)
        for entry in record_entries(record)
    ]


def record_problem(record: Any) -> str | None:
    """What is wrong with a record read from a log (``None``: nothing), as a short phrase naming the field."""
    if not isinstance(record, dict):
        return f"a record must be a JSON object, got {json.dumps(record)}"
    missing = [field for field in FIELDS if field not in record]
    if missing:
        return f"a record lacks {missing}"
    for field in ("timestep", "env_index", "action"):
        if not _is_integer(record[field]) or record[field] < 0:
            return f"{field} must be an integer >= 0, got {json.dumps(record[field])}"
    if not _is_integer(record["label"]) or record["label"] not in (0, 1):
        return f"label must be 0 or 1, got {json.dumps(record['label'])}"
    if record["kind"] not in KINDS:
        return f"kind must be one of {KINDS}, got {json.dumps(record['kind'])}"
    if not isinstance(record["trainer"], str):
        return f"trainer must be a string, got {json.dumps(record['trainer'])}"
    for field in ("shown_at", "pressed_at"):
        if not _is_time(record[field]):
            return f"{field} must be a number of seconds or null, got {json.dumps(record[field])}"
    if not isinstance(record["observation"], (list, dict)):
        return f"observation must be a list or an object, got {json.dumps(record['observation'])}"
    others_weight, n_actions = record.get("others_weight"), record.get("n_actions")
    if others_weight is not None:
        if not _is_number(others_weight) or not 0 <= others_weight <= 1:
            return f"others_weight must be in [0, 1], got {json.dumps(others_weight)}"
        if not _is_integer(n_actions) or not 0 <= record["action"] < n_actions:
            return f"n_actions must be an integer above the action ({record['action']}), got {json.dumps(n_actions)}"
    credit = record.get("credit")
    if credit is not None:
        if not isinstance(credit, list) or not credit:
            return f"credit must be a non-empty list of frames, got {json.dumps(credit)[:60]}"
        for frame in credit:
            if not isinstance(frame, dict) or any(field not in frame for field in CREDIT_FIELDS):
                return f"credit: each frame must be an object with {list(CREDIT_FIELDS)}"
            if not _is_integer(frame["timestep"]) or frame["timestep"] < 0 or not _is_integer(frame["taken"]):
                return "credit: a frame's timestep and taken must be integers >= 0"
            weight = frame["weight"]
            if not _is_number(weight) or not 0 < weight <= 1:
                return f"credit: a frame's weight must be in (0, 1], got {json.dumps(weight)}"
            if not isinstance(frame["observation"], (list, dict)):
                return "credit: a frame's observation must be a list or an object"
    return None


def record_entries(record: dict[str, Any]) -> list[PressEntry]:
    """The labels a record gives: a key press credited to frames (``credit``), or one label (a record without it)."""
    credit = record.get("credit")
    if credit is None:
        return [PressEntry(record["timestep"], record["action"], record["label"], 1.0, record["observation"])]
    frames = [CreditedFrame(f["timestep"], f["taken"], float(f["weight"]), f["observation"]) for f in credit]
    return press_entries(
        record["kind"], record["action"], record["label"], frames, record.get("n_actions"), record.get("others_weight")
    )


class FeedbackLogWriter:
    """
    Appends records to a JSON-lines file, one line per label, each flushed and synced to disk as it is written
    (a crash or a Ctrl-C loses no label already written; an existing log is continued). If the existing log's
    last line was cut off (a crash while it was being written: it does not end in a newline), that partial line,
    which never held a complete record, is removed first, so that the next record starts a line of its own.
    Safe to call from several threads.

    :param path: the log file (its folder is created)
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._file = self.path.open("a+b")
        try:
            self._drop_partial_last_line()
        except BaseException:
            self._file.close()
            raise
        self.n_written = 0

    def _drop_partial_last_line(self) -> None:
        size = self._file.seek(0, os.SEEK_END)
        if size == 0:
            return
        self._file.seek(size - 1)
        if self._file.read(1) == b"\n":
            return
        # Back to the end of the last complete line (or the start of the file)
        end, chunk = size, 65536
        while end > 0:
            start = max(0, end - chunk)
            self._file.seek(start)
            newline = self._file.read(end - start).rfind(b"\n")
            if newline >= 0:
                self._file.truncate(start + newline + 1)
                break
            end = start
        else:
            self._file.truncate(0)
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.seek(0, os.SEEK_END)

    def write(self, record: dict[str, Any]) -> None:
        """Append one record (as made by ``make_record``)."""
        line = (json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n").encode("utf-8")
        with self._lock:
            self._file.write(line)
            self._file.flush()
            os.fsync(self._file.fileno())
            self.n_written += 1

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.close()

    def __enter__(self) -> "FeedbackLogWriter":
        return self

    def __exit__(self, *args: Any) -> None:
        self.close()


def _observation_batch(observation: Any, observation_space: spaces.Space) -> Any:
    """A record's observation as a batch of one for ``observation_space`` (checked)."""
    if isinstance(observation_space, spaces.Dict):
        return {key: np.asarray([value]) for key, value in observation.items()}
    obs = np.asarray([observation], dtype=observation_space.dtype)
    if obs.shape[1:] != observation_space.shape:
        raise ValueError(
            f"observation_space: the log's observations have shape {obs.shape[1:]}, the space {observation_space.shape}"
        )
    return obs


class FeedbackLog:
    """
    A recorded log of labels (see ``FeedbackLogWriter``), read back.

    :param path: the log file
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = pathlib.Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"path: no feedback log at {self.path}")

    def records(self, skip_bad: bool = False) -> Iterator[dict[str, Any]]:
        """
        Every record, in order. A last line cut short by a crash (it lacks its newline) is skipped; any other bad
        line (not JSON, not a record, a field of the wrong type) is an error naming the line, or, with
        ``skip_bad``, skipped and counted (``skipped``, and ``first_bad`` names the first).

        :param skip_bad: skip the bad lines instead of raising
        """
        self.skipped = 0
        self.first_bad: str | None = None
        text = self.path.read_text(encoding="utf-8")
        lines = text.split("\n")
        for number, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError as error:
                if number == len(lines):  # no newline after it: written when the process died
                    return
                problem: str | None = f"not a JSON line ({error})"
            else:
                problem = record_problem(record)
            if problem is None:
                yield record
                continue
            where = f"{self.path}:{number}: {problem}"
            if not skip_bad:
                raise ValueError(where)
            self.skipped += 1
            self.first_bad = self.first_bad or where

    def to_buffer(
        self, observation_space: spaces.Space, action_space: spaces.Discrete, device: str = "auto"
    ) -> FeedbackBuffer:
        """
        The labels as a ``FeedbackBuffer`` (each with its time step and trainer; where a trainer labelled the same step
        and action again, the last label counts), e.g. for
        ``model.feedback_buffer = log.to_buffer(model.observation_space, model.action_space)`` then
        ``model.train_feedback()``.

        :param observation_space: the observation space of the agent that learns from them
        :param action_space: its action space
        :param device: where the buffer's samples go
        """
        buffer = FeedbackBuffer(observation_space, action_space, device)
        stored: dict[LabelKey, int] = {}  # a label given again replaces the earlier one
        for record in self.records():
            for key, entry in record_keys(record):
                if key in stored:
                    buffer.relabel(stored[key], entry.label, entry.weight)
                    continue
                if not 0 <= entry.action < action_space.n:
                    raise ValueError(f"action_space: the log has action {entry.action}, outside {action_space}")
                stored[key] = len(buffer)
                buffer.add(
                    _observation_batch(entry.observation, observation_space),
                    np.asarray([entry.action]),
                    np.asarray([entry.label]),
                    np.asarray([entry.timestep]),
                    trainer=record["trainer"],
                    weights=None if entry.weight == 1.0 else np.asarray([entry.weight]),
                )
        return buffer

    def summary(self, skip_bad: bool = False) -> dict[str, Any]:
        """
        Key presses, the labels they give (a press credited to several frames gives one label per frame, advice
        one per action, see ``press_entries``; a label given again counts once, its last value: ``replaced`` counts
        those given again), the frames credited, the positive rate, presses per minute (``labels_per_minute``),
        reaction times (pressed_at minus when the frame credited most was shown, seconds), labels per trainer; with
        ``skip_bad``, also the bad lines skipped (``skipped``, ``first_bad``).

        :param skip_bad: skip the bad lines (see ``records``) instead of raising
        """
        records = list(self.records(skip_bad))
        keyed = [record_keys(record) for record in records]
        labels = {key: entry.label for pairs in keyed for key, entry in pairs}  # the last of each
        given = sum(len(pairs) for pairs in keyed)
        pressed = [r["pressed_at"] for r in records if r["pressed_at"] is not None]
        reaction = [
            r["pressed_at"] - r["shown_at"] for r in records if r["pressed_at"] is not None and r["shown_at"] is not None
        ]
        minutes = (max(pressed) - min(pressed)) / 60.0 if len(pressed) >= 2 else 0.0
        trainers: dict[str, int] = {}
        for key in labels:
            trainers[key[4]] = trainers.get(key[4], 0) + 1
        return {
            "presses": len(records),
            "labels": len(labels),
            "credited_frames": sum(len(record.get("credit") or [None]) for record in records),
            "positive_rate": float(np.mean(list(labels.values()))) if labels else math.nan,
            "advice": sum(r["kind"] == "advice" for r in records),
            "labels_per_minute": len(pressed) / minutes if minutes > 0 else math.nan,
            "reaction_times": reaction,
            "trainers": trainers,
            "timesteps": (min(r["timestep"] for r in records), max(r["timestep"] for r in records)) if records else None,
            "skipped": self.skipped,
            "first_bad": self.first_bad,
            "replaced": given - len(labels),
        }
