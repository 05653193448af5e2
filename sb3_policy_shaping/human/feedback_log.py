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
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_policy_shaping.common.feedback_buffer import FeedbackBuffer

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
    if isinstance(observation, dict):
        obs: Any = {key: np.asarray(value).tolist() for key, value in observation.items()}
    else:
        obs = np.asarray(observation).tolist()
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


def _is_integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_time(value: Any) -> bool:
    return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value))


def label_key(timestep: int, env_index: int, action: int, trainer: str) -> tuple[int, int, int, str]:
    """What a label is about: its step, environment, action and trainer (a second label of one key replaces the first)."""
    return (int(timestep), int(env_index), int(action), str(trainer))


def _record_key(record: dict[str, Any]) -> tuple[int, int, int, str]:
    return label_key(record["timestep"], record["env_index"], record["action"], record["trainer"])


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
    return None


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
        stored: dict[tuple[int, int, int, str], int] = {}  # a label given again replaces the earlier one
        for record in self.records():
            key = _record_key(record)
            if key in stored:
                buffer.relabel(stored[key], record["label"])
                continue
            stored[key] = len(buffer)
            observation = record["observation"]
            if isinstance(observation_space, spaces.Dict):
                obs: Any = {key: np.asarray([value]) for key, value in observation.items()}
            else:
                obs = np.asarray([observation], dtype=observation_space.dtype)
                if obs.shape[1:] != observation_space.shape:
                    raise ValueError(
                        f"observation_space: the log's observations have shape {obs.shape[1:]}, "
                        f"the space {observation_space.shape}"
                    )
            if not 0 <= record["action"] < action_space.n:
                raise ValueError(f"action_space: the log has action {record['action']}, outside {action_space}")
            buffer.add(
                obs,
                np.asarray([record["action"]]),
                np.asarray([record["label"]]),
                np.asarray([record["timestep"]]),
                trainer=record["trainer"],
            )
        return buffer

    def summary(self, skip_bad: bool = False) -> dict[str, Any]:
        """
        Labels (a label given again counts once, its last value: ``replaced`` counts those given again), positive
        rate, labels per minute, reaction times (pressed_at - shown_at, seconds), per trainer; with ``skip_bad``,
        also the bad lines skipped (``skipped``, ``first_bad``).

        :param skip_bad: skip the bad lines (see ``records``) instead of raising
        """
        given = list(self.records(skip_bad))
        last = {_record_key(record): record for record in given}  # the last label of each step, action and trainer
        records = list(last.values())
        pressed = [r["pressed_at"] for r in records if r["pressed_at"] is not None]
        reaction = [
            r["pressed_at"] - r["shown_at"] for r in records if r["pressed_at"] is not None and r["shown_at"] is not None
        ]
        minutes = (max(pressed) - min(pressed)) / 60.0 if len(pressed) >= 2 else 0.0
        trainers: dict[str, int] = {}
        for record in records:
            trainers[record["trainer"]] = trainers.get(record["trainer"], 0) + 1
        return {
            "labels": len(records),
            "positive_rate": float(np.mean([r["label"] for r in records])) if records else math.nan,
            "advice": sum(r["kind"] == "advice" for r in records),
            "labels_per_minute": len(pressed) / minutes if minutes > 0 else math.nan,
            "reaction_times": reaction,
            "trainers": trainers,
            "timesteps": (min(r["timestep"] for r in records), max(r["timestep"] for r in records)) if records else None,
            "skipped": self.skipped,
            "first_bad": self.first_bad,
            "replaced": len(given) - len(records),
        }
