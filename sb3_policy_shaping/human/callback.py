"""A person teaches the agent from a web browser: ``HumanFeedbackCallback``."""

import collections
import math
import os
import queue
import time
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_policy_shaping import paper
from sb3_policy_shaping.checks import (
    check_non_negative,
    check_non_negative_int,
    check_positive,
    check_positive_int,
    check_probability,
)
from sb3_policy_shaping.common.callbacks import LabelingCallback
from sb3_policy_shaping.common.feedback_buffer import flat_rows
from sb3_policy_shaping.common.queries import QuerySchedule, check_callback_queries, choose_schedule
from sb3_policy_shaping.human.credit import (
    FIT_EVERY,
    FIT_PRESSES,
    FIT_SHIFTS,
    MAX_CREDIT_WINDOW,
    MIN_PRESSES_TO_FIT,
    ReactionTimeDensity,
    credited_frames,
    fit_shift,
    make_density,
)
from sb3_policy_shaping.human.feedback_log import (
    CreditedFrame,
    FeedbackLogWriter,
    LabelKey,
    credit_record,
    label_key,
    make_record,
    press_entries,
)
from sb3_policy_shaping.human.rendering import check_frame, jpeg_data_url
from sb3_policy_shaping.human.server import FRAME, ControlEvent, FeedbackServer, LabelEvent, action_labels, check_trainer
from sb3_policy_shaping.human.tasks import TaskDescription, describe_task
from sb3_policy_shaping.teachers.oracles import ADVICE_OTHERS_WEIGHT

#: Hosts that only this machine reaches
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
#: ``+`` and ``-`` change the pace by this factor, within [fps / MAX_SLOWDOWN, fps * MAX_SPEEDUP]
SPEED_STEP = 1.5
MAX_SPEEDUP = 4.0
MAX_SLOWDOWN = 8.0
#: The ring of recent steps holds at least this many seconds of frames (at the fastest pace)
HISTORY_SECONDS = 10.0
#: The most events from the pages handled at one training step (the rest wait for the next steps)
MAX_EVENTS_PER_STEP = 64


def _jsonable(observation: Any) -> Any:
    """An observation as JSON (lists of numbers; a non-finite number as null)."""
    if isinstance(observation, dict):
        return {key: _jsonable(value) for key, value in observation.items()}
    values = np.asarray(observation, dtype=np.float64).reshape(-1)
    return [float(value) if math.isfinite(value) else None for value in values.tolist()]


def _frame_steps(event: LabelEvent) -> np.ndarray:
    """The steps of the frames a press names."""
    return np.array([frame[0] for frame in event.frames], dtype=np.int64)


def _frame_intervals(event: LabelEvent) -> np.ndarray:
    """How long before the press each frame it names appeared and was replaced, shape (n, 2)."""
    return np.array([(frame[1], frame[2]) for frame in event.frames], dtype=np.float64).reshape(-1, 2)


def _row(observations: np.ndarray | dict[str, np.ndarray], index: int) -> Any:
    if isinstance(observations, dict):
        return {key: value[index] for key, value in observations.items()}
    return observations[index]


def _finite_or_none(value: Any) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


class HumanFeedbackCallback(LabelingCallback):
    """
    A person teaches the agent from a web browser. On training start it serves a page (``url``, with its access
    token, printed once); while feedback is on (the first ``feedback_stop`` steps) it streams the frames of
    environment 0 to the page at ``fps`` frames a second (the training waits between frames so that a person can
    follow) and turns the person's key presses into labels in the model's feedback buffer, through
    ``deliver_labels`` (as ``TeacherFeedbackCallback`` does for a simulated teacher). After ``feedback_stop`` the
    training runs at full speed and the page shows progress about once every ``progress_interval`` seconds. The
    server stops when training ends or fails.

    On the page: ``g``/``ArrowRight``: the action shown was right (label 1); ``b``/``ArrowLeft``: it was wrong
    (label 0); digit ``k``: advice, action ``k`` was the right one (label 1 for action ``k``, and label 0 for each
    other action at ``advice_others_weight``, as ``AdviceTeacher``'s advice); ``Space``: pause/resume training;
    ``+``/``-``: faster/slower. The page states the task and names the actions (``task``, ``action_names``). A key
    press is credited to the frames shown before it (``credit``; by default the one on screen ``reaction_time``
    seconds before it, by the page's clock).

    Each frame shows the state right after the step's action; the labels are about (the observation the action was
    taken in, the action). When the step ended an episode, the vectorized environment has already reset: its frame
    shows the first state of the next episode, and the frame message says ``done: true`` (the page shows "episode
    ended: new episode shown"); a label still goes to the last step of the episode that ended. The environment must
    be made with ``render_mode="rgb_array"``: it renders once when training starts (an env that cannot render fails
    then, with an error naming ``render_mode``), then only while a page is connected. ``Space`` pauses training at
    any time, also after ``feedback_stop``. Logs ``feedback/labels``, ``feedback/human_labels``,
    ``feedback/refused_labels`` and ``feedback/rejected_messages`` (messages from pages that were refused: malformed,
    too many, wrong origin).

    The agent asks: which steps the person is asked about is the model's ``feedback_query`` within its
    ``feedback_budget`` (every step by default, as in the paper), or this callback's ``query`` and ``budget``, as for
    ``TeacherFeedbackCallback``. The page shows environment 0 only, so only its steps are asked about: each step of
    environment 0 in the feedback period whose frame goes to the pages is put to the query schedule (``select``,
    with environment 0's uncertainty score for ``"uncertainty"``), and the frame of a step it selects says
    ``"asks": true``; the page marks that frame ("The agent asks: is this action right?") while it is on screen,
    and no other. With ``"every_step"`` and no budget every step is open and no frame is marked. A person may still
    label any frame shown, asked or not. Queries are counted as the schedule counts them: a selected step is a query
    whether or not a label comes, and also when its frame never reached a page (a page that does not keep up with
    ``fps`` gets only the newest frame; a frame replaced before it went out is a query lost); the steps that run
    while no page is connected (``wait_for_viewer=False``) are not put to the schedule and spend nothing. (With
    several environments the steps of the others are never asked about: a ``"random"`` schedule then asks about
    those of its steps that fall on environment 0.) Logs ``feedback/queries`` and, with a budget,
    ``feedback/budget_left`` while feedback is on; the page shows both.

    Security: the server listens on ``host`` (this machine only, by default); every request needs the random token
    of ``url``, and the websocket an ``Origin`` of the server's own address.

    :param host: the address to listen on; another than ``127.0.0.1``/``localhost`` gives a warning (anyone who
        reaches it with the token can label)
    :param port: the port (0: a free one)
    :param fps: frames a second while feedback is on (the pace of training then)
    :param feedback_stop: number of time steps after which the person's feedback stops (>= 0)
    :param reaction_time: with ``credit="point"``, a key press labels the step shown this many seconds before it (0:
        the one on screen)
    :param wait_for_viewer: whether the feedback period waits for a page to be connected (training blocks until
        then, and while no page is connected); otherwise training runs on, unseen, without a page
    :param feedback_log: a JSON-lines file every label is appended to (``FeedbackLogWriter``), or ``None``
    :param trainer: the name labels are recorded under (a page may give another with ``&trainer=<name>``): 1 to 64
        letters, digits, spaces or ``-_.@``
    :param history: how many of the most recent steps are kept for late labels; at least 10 seconds of frames at
        the fastest pace are kept whatever the value
    :param max_presses_per_second: key presses a page may send a second (twice as many at once); more are refused
    :param progress_interval: seconds between the frames shown after ``feedback_stop``
    :param jpeg_quality: JPEG quality of the frames (1 to 95)
    :param verbose: verbosity level (1: say when the feedback starts, pauses and stops)
    :param query: which steps to ask about (``"every_step"``, ``"random"``, ``"uncertainty"``); ``None``: the
        model's ``feedback_query`` and ``feedback_budget``
    :param budget: the number of queries in the feedback period, with ``query`` (``None``: no limit)
    :param credit: which frames a key press is credited to (credit over time): ``"point"`` (the frame on screen
        ``reaction_time`` before the press), ``"gamma"`` (TAMER's Gamma(2, 0.28) s), ``"uniform"`` (TAMER's [0.2, 0.6]
        s), a ``ReactionTimeDensity``, or a callable density of the delay in seconds; each frame shown in the window
        before the press (by the page's clock) gets the probability that the press was about it, frames below
        ``MIN_CREDIT_WEIGHT`` none; the labels go to the buffer with those weights, and the losses weigh them
    :param credit_parameters: the density's shape parameters (``"gamma"``: shape, scale, location; ``"uniform"``:
        low, high; a callable: window)
    :param fit_reaction_time: fit each trainer's reaction time: once they pressed ``MIN_PRESSES_TO_FIT`` times, and
        every ``FIT_EVERY`` presses after, the density is moved to where their labels agree most with each other
        (``fit_shift``; a move must beat the density as given beyond the noise); it credits their later presses, and
        is logged as ``feedback/reaction_time/<trainer>`` (the median, seconds)
    :param task: the task's goal as the page states it (``None``: the known task's, ``KNOWN_TASKS``, else the env id)
    :param action_names: a name per action for the page (``None``: the known task's, else the env's
        ``action_names``, else ``action k``)
    :param observation_names: a name per entry of a flat observation for the page's observation panel
    :param model_path: where the model is saved at the end (said on the page when training ends)
    :param advice_others_weight: the weight, in [0, 1], of the label "not optimal" that advice (a digit key) gives
        each action it does not name (0: none); default ``ADVICE_OTHERS_WEIGHT`` (0.5), measured best for
        ``AdviceTeacher``
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        fps: float = 10.0,
        feedback_stop: int = paper.FEEDBACK_STOP,
        reaction_time: float = 0.2,
        wait_for_viewer: bool = True,
        feedback_log: str | os.PathLike | None = None,
        trainer: str = "anonymous",
        history: int = 1,
        max_presses_per_second: float = 20.0,
        progress_interval: float = 1.0,
        jpeg_quality: int = 80,
        verbose: int = 0,
        query: str | None = None,
        budget: int | None = None,
        credit: Any = "point",
        credit_parameters: dict[str, float] | None = None,
        fit_reaction_time: bool = False,
        task: str | None = None,
        action_names: Sequence[str] | None = None,
        observation_names: Sequence[str] | None = None,
        model_path: str | os.PathLike | None = None,
        advice_others_weight: float = ADVICE_OTHERS_WEIGHT,
    ) -> None:
        fps = check_positive(fps, "fps")
        history = max(check_positive_int(history, "history"), math.ceil(HISTORY_SECONDS * fps * MAX_SPEEDUP))
        super().__init__(history=history, verbose=verbose)
        self.host = str(host)
        self.port = check_non_negative_int(port, "port")
        self.fps = fps
        self.feedback_stop = check_non_negative_int(feedback_stop, "feedback_stop")
        self.reaction_time = check_non_negative(reaction_time, "reaction_time")
        self.credit = credit
        self.credit_parameters = dict(credit_parameters or {})
        #: The reaction-time density presses are credited with (each trainer's own once fitted: ``density_of``)
        self.density = make_density(credit, self.reaction_time, **self.credit_parameters)
        self.fit_reaction_time = bool(fit_reaction_time)
        self.task = None if task is None else str(task)
        self.given_action_names = None if action_names is None else [str(name) for name in action_names]
        self.given_observation_names = None if observation_names is None else [str(name) for name in observation_names]
        self.model_path = None if model_path is None else os.fspath(model_path)
        self.advice_others_weight = check_probability(advice_others_weight, "advice_others_weight", "a weight")
        #: What the page says of the task (set when training starts)
        self.description: TaskDescription | None = None
        self.wait_for_viewer = bool(wait_for_viewer)
        self.feedback_log = None if feedback_log is None else os.fspath(feedback_log)
        self.trainer = check_trainer(trainer)
        self.max_presses_per_second = check_positive(max_presses_per_second, "max_presses_per_second")
        self.progress_interval = check_positive(progress_interval, "progress_interval")
        if not 1 <= int(jpeg_quality) <= 95:
            raise ValueError(f"jpeg_quality must be in [1, 95], got {jpeg_quality}")
        self.jpeg_quality = int(jpeg_quality)
        check_callback_queries(query, budget, self.feedback_stop)
        self.query, self.budget = query, budget
        #: Which steps of environment 0 the person is asked about (set when training starts)
        self.query_schedule: QuerySchedule | None = None
        if self.host not in LOOPBACK_HOSTS:
            warnings.warn(
                f"HumanFeedbackCallback listens on {self.host!r}, not only on this machine: anyone who can reach it "
                "and has the address with its token can label the agent's actions (and pause its training)",
                stacklevel=2,
            )
        self.server: FeedbackServer | None = None
        self.log_writer: FeedbackLogWriter | None = None
        self.action_names: list[str] = []
        self._reset_run_state()

    def _reset_run_state(self) -> None:
        #: Labels stored from the pages (this ``learn``), refused ones, and the current pace
        self.labels_given = 0
        self.refused_labels = 0
        #: Key presses handled (each credited to one frame or more)
        self.presses = 0
        #: The buffer index of each label given, by its ``label_key``: a press about it again replaces that label
        self._labelled: dict[LabelKey, int] = {}
        #: Each trainer's fitted density, and the presses it is fitted to
        self._densities: dict[str, ReactionTimeDensity] = {}
        self._fit_presses: dict[str, collections.deque] = {}
        self._presses_since_fit: dict[str, int] = {}
        self._fitted: set[str] = set()
        self.current_fps = self.fps
        self.paused = False
        self.episode_returns: list[float] = []
        self._episode_return = 0.0
        self._next_frame = 0.0
        self._last_progress = -math.inf
        self._last_frame: dict[str, Any] | None = None
        self._last_sent: tuple[int, int] | None = None
        self._announced_wait = False
        self._announced_finish = False
        self._logged_rejected = 0

    @property
    def url(self) -> str | None:
        """The page's address with its access token (``None`` while no server runs)."""
        server = self.server
        return None if server is None or not server.running else server.url

    @property
    def credit_window(self) -> float:
        """How many seconds before a press the page names the frames shown (those the press may be credited to)."""
        window = self.density.window + (float(FIT_SHIFTS.max()) if self.fit_reaction_time else 0.0)
        return min(MAX_CREDIT_WINDOW, window + 2.0 / self.fps)

    @property
    def feedback_on(self) -> bool:
        """Whether the current step is in the feedback period."""
        return self.num_timesteps - self.training_env.num_envs < self.feedback_stop

    # --- setting up and stopping ------------------------------------------------------------------------------

    def _init_callback(self) -> None:
        super()._init_callback()
        env = self.training_env
        try:
            render_mode = env.get_attr("render_mode", indices=0)[0]
        except AttributeError:
            render_mode = getattr(env, "render_mode", None)
        if render_mode != "rgb_array":
            raise ValueError(
                f"HumanFeedbackCallback shows the frames of environment 0, which needs render_mode='rgb_array' "
                f"(it has render_mode={render_mode!r}): make it with gym.make(env_id, render_mode='rgb_array') or "
                f"make_vec_env(env_id, env_kwargs={{'render_mode': 'rgb_array'}})"
            )
        n_actions = int(self.learner.feedback_buffer.action_space.n)
        try:
            names = env.get_attr("action_names", indices=0)[0]
        except AttributeError:
            names = None
        try:
            spec = env.get_attr("spec", indices=0)[0]
        except AttributeError:
            spec = None
        space = self.learner.observation_space
        size = int(space.shape[0]) if isinstance(space, spaces.Box) and len(space.shape) == 1 else None
        self.description = describe_task(
            getattr(spec, "id", None),
            n_actions,
            size,
            task=self.task,
            action_names=self.given_action_names,
            observation_names=self.given_observation_names,
            env_action_names=names,
        )
        self.action_names = action_labels(self.description.action_names, n_actions)
        model = self.learner
        # (the model's schedule, or this callback's own, kept for a continued learn(); a new run resets it when
        # training starts)
        schedule = choose_schedule(model, self.query, self.budget, self.feedback_stop, self.query_schedule)
        self.query_schedule = schedule

    @property
    def marks_queries(self) -> bool:
        """Whether the page marks the steps asked about (not with ``"every_step"`` and no budget: all are open)."""
        schedule = self.query_schedule
        return schedule is not None and not (schedule.strategy == "every_step" and schedule.budget is None)

    def _render(self) -> np.ndarray:
        # Once when training starts (the check), then only while a page watches
        try:
            return check_frame(self.training_env.env_method("render", indices=0)[0])
        except Exception as error:
            raise RuntimeError(
                f"HumanFeedbackCallback: environment 0 (render_mode='rgb_array') cannot render: {error} "
                "(MuJoCo without a display needs MUJOCO_GL=egl or osmesa)"
            ) from error

    def _on_training_start(self) -> None:
        self._shutdown()  # a server left by an earlier learn() that failed
        self._reset_run_state()
        assert self.query_schedule is not None
        if self.num_timesteps == 0:  # a new run (not learn(reset_num_timesteps=False)): the whole budget again
            self.query_schedule.reset()
        self._render()  # an env that cannot render fails now, not when a page connects mid-training
        assert self.description is not None
        server = FeedbackServer(
            n_actions=len(self.action_names),
            host=self.host,
            port=self.port,
            trainer=self.trainer,
            hello={
                "action_names": self.action_names,
                "task": self.description.task,
                "observation_names": self.description.observation_names,
                "directional": self.description.directional,
                "reaction_time": self.reaction_time,
                # How far back the page names the frames a press may be about (a fit may move the density later)
                "credit_window": self.credit_window,
                "credit": self.density.describe(),
                "advice_others_weight": self.advice_others_weight,
                "fps": self.fps,
                "feedback_stop": self.feedback_stop,
                "schedule_name": self._schedule()[0],
            },
            max_presses_per_second=self.max_presses_per_second,
            sent_history=2 * self.history,  # more than the ring: a step gone from it is refused by the ring
        )
        server.start()  # (an OSError naming the port if it cannot listen)
        self.server = server
        try:
            if self.feedback_log is not None:
                self.log_writer = FeedbackLogWriter(self.feedback_log)
        except BaseException:
            self._shutdown()
            raise
        print(f"Open {server.url} in a browser to teach the agent", flush=True)

    def _on_training_end(self) -> None:
        self._shutdown()

    def on_learn_exit(self) -> None:
        self._shutdown()  # (a learn() that failed: SB3 calls no _on_training_end)

    def _shutdown(self) -> None:
        """Stop the server and close the log; never raises (a problem is a warning: training has ended anyway)."""
        server, self.server = self.server, None
        if server is not None:
            try:
                end = {"type": "end", **self._state(), "model_path": self.model_path, "feedback_log": self.feedback_log}
                server.broadcast(end)  # sent before the server closes
            except Exception as error:
                warnings.warn(f"HumanFeedbackCallback: the end of training was not sent to the pages: {error}", stacklevel=2)
            try:
                server.stop()
            except Exception as error:
                warnings.warn(f"HumanFeedbackCallback: the feedback server did not stop cleanly: {error}", stacklevel=2)
            if self.logger is not None:
                self.logger.record("feedback/rejected_messages", server.rejected_messages)
        writer, self.log_writer = self.log_writer, None
        if writer is not None:
            try:
                writer.close()
            except Exception as error:
                warnings.warn(f"HumanFeedbackCallback: the feedback log did not close: {error}", stacklevel=2)

    def close(self) -> None:
        """Stop the server now (``learn()`` does it by itself when it ends or fails)."""
        self._shutdown()

    # --- every step ---------------------------------------------------------------------------------------------

    def _on_step(self) -> bool:
        server = self.server
        if server is None:
            return True
        rewards, dones = self.locals.get("rewards"), self.locals.get("dones")
        done = False
        if rewards is not None and dones is not None:
            self._episode_return += float(np.asarray(rewards).reshape(-1)[0])
            done = bool(np.asarray(dones).reshape(-1)[0])
            if done:
                self.episode_returns.append(self._episode_return)
                self._episode_return = 0.0
        if not server.events.empty():
            self._drain()
        if self.feedback_on:
            steps = self.record_current_step()
            if self.wait_for_viewer and server.n_viewers == 0:
                self._wait()
            if server.n_viewers > 0:
                self._wait(until=self._next_frame)  # the pace (and a pause)
                asks = self._ask(int(steps[0])) if server.n_viewers > 0 else False
                self._send_frame(int(steps[0]), feedback=True, done=done, asks=asks)
                self._next_frame = max(time.perf_counter(), self._next_frame) + 1.0 / self.current_fps
            self._log_queries()
        else:
            if not self._announced_finish:
                self._announced_finish = True
                server.publish_state({"type": "state", **self._state()})
                if self.verbose >= 1:
                    schedule = self.query_schedule
                    asked = f", {schedule.queries} queries" if schedule is not None and self.marks_queries else ""
                    print(
                        f"HumanFeedbackCallback: feedback stopped at {self.feedback_stop} steps, {self.labels_given} labels"
                        f"{asked}"
                    )
            if self.paused:
                self._wait()  # (a pause works after feedback_stop too)
            if server.n_viewers > 0 and time.perf_counter() - self._last_progress >= self.progress_interval:
                self._last_progress = time.perf_counter()
                self._send_frame(self.num_timesteps - self.training_env.num_envs, feedback=False, done=done)
        if server.rejected_messages != self._logged_rejected:  # (recorded when it changes: a step costs less)
            self._logged_rejected = server.rejected_messages
            self.logger.record("feedback/rejected_messages", server.rejected_messages)
        return True

    def _ask(self, step: int) -> bool:
        """Whether the step ``step`` of environment 0, about to be shown, is asked about (counted by the schedule)."""
        schedule = self.query_schedule
        assert schedule is not None
        scores = None
        if schedule.strategy == "uncertainty":
            all_scores = self.learner.query_scores()
            scores = None if all_scores is None else np.asarray(all_scores).reshape(-1)[0:1]  # environment 0's
        asked = bool(schedule.select(np.array([step], dtype=np.int64), scores)[0])
        return asked and self.marks_queries

    def _log_queries(self) -> None:
        schedule = self.query_schedule
        assert schedule is not None
        self.logger.record("feedback/queries", schedule.queries)
        if schedule.budget is not None:
            self.logger.record("feedback/budget_left", schedule.budget_left)

    def _wait(self, until: float | None = None) -> None:
        """Wait (handling the pages' events) while paused, while no page watches (``wait_for_viewer``), and until
        ``until`` (a ``time.perf_counter`` time)."""
        server = self.server
        assert server is not None
        while True:
            if not server.running:
                raise RuntimeError(
                    "HumanFeedbackCallback: the feedback server stopped during training (see the log for why): "
                    "no page can connect, training cannot go on waiting for one"
                )
            server.wake.clear()
            self._drain()
            if self.paused and server.n_viewers == 0 and not (self.wait_for_viewer and self.feedback_on):
                self.paused = False  # nobody is left to resume it
            no_viewer = self.wait_for_viewer and server.n_viewers == 0 and self.feedback_on
            if no_viewer and not self._announced_wait:
                self._announced_wait = True
                print("HumanFeedbackCallback: training waits for a page at the address above", flush=True)
            if self.paused or no_viewer:
                server.wake.wait(0.1)
                continue
            remaining = 0.0 if until is None else until - time.perf_counter()
            if remaining <= 0:
                return
            server.wake.wait(min(remaining, 0.05))

    def _drain(self) -> None:
        """Handle the events the pages sent (at most ``MAX_EVENTS_PER_STEP``: a flood cannot stall a step)."""
        server = self.server
        assert server is not None
        labelled = False
        for _ in range(MAX_EVENTS_PER_STEP):
            try:
                event = server.events.get_nowait()
            except queue.Empty:
                break
            try:
                if isinstance(event, LabelEvent):
                    labelled = self._handle_label(event) or labelled
                else:
                    self._handle_control(event)
            except Exception as error:  # (a page's event never stops training)
                server.count_rejected()
                server.send(event.connection, {"type": "error", "message": f"refused: {type(error).__name__}: {error}"})
        if labelled:  # one state for the step's labels, not one per label: the work per step stays bounded
            server.publish_state({"type": "state", **self._state()})

    def _refuse(self, event: LabelEvent, message: str) -> None:
        assert self.server is not None
        self.refused_labels += 1
        self.logger.record("feedback/refused_labels", self.refused_labels)
        self.server.send(event.connection, {"type": "error", "message": message, "step": event.timestep})

    def density_of(self, trainer: str) -> ReactionTimeDensity:
        """The reaction-time density a press of ``trainer`` is credited with (fitted to them once they pressed enough)."""
        return self._densities.get(trainer, self.density)

    def _credit(self, event: LabelEvent) -> tuple[np.ndarray, np.ndarray]:
        """The steps a press is credited to (in the feedback period, still kept) and their weights."""
        if not event.frames:  # (a message that names its step: about that step only)
            steps, weights = np.array([event.timestep], dtype=np.int64), np.ones(1)
        else:
            kept, weights = credited_frames(self.density_of(event.trainer), _frame_intervals(event))
            steps = _frame_steps(event)[kept]
        usable = (steps < self.feedback_stop) & self.recent_steps.contains(steps)
        return steps[usable], weights[usable]

    def _remember_for_fit(self, event: LabelEvent) -> None:
        """Keep a press's frames to fit the trainer's reaction time to (``fit_reaction_time``)."""
        steps = _frame_steps(event)
        kept = self.recent_steps.contains(steps)
        if not kept.any():
            return
        observations, taken, _ = self.recent_steps.get(steps[kept])
        actions = np.full(int(kept.sum()), event.action) if event.kind == "advice" else np.asarray(taken)
        intervals = _frame_intervals(event)[kept]
        presses = self._fit_presses.setdefault(event.trainer, collections.deque(maxlen=FIT_PRESSES))
        presses.append((intervals, flat_rows(observations), actions, steps[kept], event.label))
        count = self._presses_since_fit.get(event.trainer, 0) + 1
        self._presses_since_fit[event.trainer] = count
        first = event.trainer not in self._fitted
        if len(presses) >= MIN_PRESSES_TO_FIT and (first or count >= FIT_EVERY):
            self._fitted.add(event.trainer)
            self._presses_since_fit[event.trainer] = 0
            self._fit(event.trainer)

    def _fit(self, trainer: str) -> None:
        """Fit ``trainer``'s reaction time: the shift of ``density`` that makes their labels agree most."""
        presses = list(self._fit_presses[trainer])
        width = max(len(press[0]) for press in presses)
        n, dimension = len(presses), presses[0][1].shape[1]
        intervals = np.full((n, width, 2), -1.0)
        observations = np.zeros((n, width, dimension))
        actions = np.zeros((n, width), dtype=np.int64)
        steps = np.zeros((n, width), dtype=np.int64)
        for row, (press_intervals, press_observations, press_actions, press_steps, _) in enumerate(presses):
            m = len(press_intervals)
            intervals[row, :m], observations[row, :m], actions[row, :m], steps[row, :m] = (
                press_intervals,
                press_observations,
                press_actions,
                press_steps,
            )
        labels = np.array([press[4] for press in presses])
        shift, agreement = fit_shift(self.density, intervals, observations, actions, steps, labels)
        if math.isfinite(agreement):
            self._densities[trainer] = self.density.shifted(shift)
            self.logger.record(f"feedback/reaction_time/{trainer}", self._densities[trainer].median)
            if self.verbose >= 1:
                print(
                    f"HumanFeedbackCallback: {trainer}'s reaction time fitted: median "
                    f"{self._densities[trainer].median:.3f} s (labels agree {agreement:.1%})"
                )

    def _handle_label(self, event: LabelEvent) -> bool:
        """Store a page's label, credited to the frames it may be about (and say so to the page), or refuse it;
        whether it was stored."""
        assert self.server is not None
        step = event.timestep
        if step >= self.feedback_stop or not self.feedback_on:  # (a label that comes after the period, too)
            self._refuse(event, f"step {step}: feedback finished at step {self.feedback_stop}, label refused")
            return False
        if self.fit_reaction_time and event.frames:
            self._remember_for_fit(event)
        steps, weights = self._credit(event)
        if len(steps) == 0:
            if event.frames:
                self._refuse(
                    event,
                    f"no frame of the feedback period still kept was on screen when this press may be about "
                    f"(credit {self.density_of(event.trainer).describe()}): label refused",
                )
            else:
                self._refuse(event, f"step {step} is no longer kept (only the last {self.history} steps are): label refused")
            return False
        observations, taken, env_indices = self.recent_steps.get(steps)
        frames = [
            CreditedFrame(int(frame_step), int(action), float(weight), _row(observations, k))
            for k, (frame_step, action, weight) in enumerate(zip(steps, taken, weights))
        ]
        top = int(np.argmax(weights))
        top_step, env_index = int(steps[top]), int(env_indices[top])
        press_action = event.action if event.kind == "advice" else int(taken[top])
        n_actions = int(self.learner.feedback_buffer.action_space.n)
        entries = press_entries(event.kind, event.action, event.label, frames, n_actions, self.advice_others_weight)
        keys = [label_key(entry.timestep, env_index, entry.action, event.trainer, top_step) for entry in entries]
        earlier = [self._labelled.get(key) for key in keys]  # the trainer labelled it before: the last label counts
        # The log first: a press whose record could not be written is not stored either (the page hears of it)
        if self.log_writer is not None:
            shown_at = event.shown_at
            if event.frames and event.pressed_at is not None:  # (when the frame credited most appeared)
                appeared = {frame[0]: frame[1] for frame in event.frames}
                shown_at = event.pressed_at - appeared[top_step]
            record = make_record(
                top_step,
                press_action,
                event.label,
                frames[top].observation,
                kind=event.kind,
                trainer=event.trainer,
                env_index=env_index,
                shown_at=shown_at,
                pressed_at=event.pressed_at,
            )
            record["credit"] = credit_record(frames)
            if event.kind == "advice":  # (how its other actions were labelled: to_buffer rebuilds the same labels)
                record["others_weight"], record["n_actions"] = self.advice_others_weight, n_actions
            record["on_screen"] = int(step)
            record["connection"] = event.connection
            if any(index is not None for index in earlier):
                record["repeat"] = True  # (it replaces labels the trainer gave about this frame before)
            self.log_writer.write(record)
        new = [position for position, index in enumerate(earlier) if index is None]
        if new:
            start = len(self.learner.feedback_buffer)
            stored = self.deliver_labels(
                np.array([entries[k].timestep for k in new]),
                np.array([entries[k].action for k in new]),
                np.array([entries[k].label for k in new]),
                event.trainer,
                weights=np.array([entries[k].weight for k in new]),
            )
            if not stored.all():  # (not expected: the steps are in the ring and the server checked the action)
                self._refuse(event, f"step {top_step}: label refused")
                return False
            for offset, position in enumerate(new):
                self._labelled[keys[position]] = start + offset
        for index, entry in zip(earlier, entries):
            if index is not None:
                self.learner.feedback_buffer.relabel(index, entry.label, entry.weight)
        self.labels_given += len(new)
        self.presses += 1
        self.logger.record("feedback/human_labels", self.labels_given)
        self.logger.record("feedback/labels", len(self.learner.feedback_buffer))
        self.server.send(
            event.connection,
            {
                "type": "ack",
                "step": top_step,
                "actions": [entry.action for entry in entries if entry.timestep == top_step],
                "labels_given": [entry.label for entry in entries if entry.timestep == top_step],
                "kind": event.kind,
                "replaced": len(entries) - len(new),
                "credited": [[int(frame.timestep), round(frame.weight, 3)] for frame in frames],
            },
        )
        return True

    def _handle_control(self, event: ControlEvent) -> None:
        assert self.server is not None
        command = event.command
        if command == "connected":
            if self._last_frame is not None:
                self.server.send(event.connection, self._last_frame, kind=FRAME, sent=self._last_sent)
            self.server.send(event.connection, {"type": "state", **self._state()})
            return
        if command == "disconnected":
            return
        if command in ("pause", "resume"):
            self.paused = command == "pause"
            if self.verbose >= 1:
                print(f"HumanFeedbackCallback: training {'paused' if self.paused else 'resumed'} at {self.num_timesteps}")
        elif command == "faster":
            self.current_fps = min(self.fps * MAX_SPEEDUP, self.current_fps * SPEED_STEP)
        elif command == "slower":
            self.current_fps = max(self.fps / MAX_SLOWDOWN, self.current_fps / SPEED_STEP)
        self.server.publish_state({"type": "state", **self._state()})

    # --- what the page shows -------------------------------------------------------------------------------------

    def _schedule(self) -> tuple[str, float | None]:
        """The name and value of the feedback's weight: beta (policy shaping) or alpha_h (TAMER)."""
        for name in ("beta", "alpha_h"):
            if hasattr(type(self.model), name):
                try:
                    return name, _finite_or_none(getattr(self.model, name))
                except Exception:
                    return name, None
        return "beta", None

    def _state(self) -> dict[str, Any]:
        name, value = self._schedule()
        try:
            temperature = _finite_or_none(getattr(self.model, "temperature", None))
        except Exception:
            temperature = None
        feedback = self.server is not None and self.model is not None and self.feedback_on
        schedule = self.query_schedule
        return {
            "num_timesteps": int(self.num_timesteps),
            # (a press may give several labels: one per frame credited, advice one per action)
            "presses": self.presses,
            "labels": self.labels_given,
            "buffer_labels": len(self.learner.feedback_buffer),
            "episode_return": _finite_or_none(self._episode_return),
            "episodes": len(self.episode_returns),
            "returns": [_finite_or_none(value) for value in self.episode_returns[-100:]],
            "temperature": temperature,
            "schedule_name": name,
            "schedule": value,
            "feedback": feedback,
            "paused": self.paused,
            "fps": self.current_fps,
            "feedback_stop": self.feedback_stop,
            # The agent's queries: marked on the page unless every step is open ("every_step", no budget)
            "marks_queries": self.marks_queries,
            "query": None if schedule is None else schedule.strategy,
            "queries": 0 if schedule is None else schedule.queries,
            "budget": None if schedule is None else schedule.budget,
            "budget_left": None if schedule is None else schedule.budget_left,
        }

    def _send_frame(self, step: int, feedback: bool, done: bool = False, asks: bool = False) -> None:
        server = self.server
        assert server is not None
        image = jpeg_data_url(self._render(), self.jpeg_quality)
        # done: the step ended an episode, and the frame already shows the next episode's first state;
        # asks: the step was selected by the query schedule (the page marks the frame: "the agent asks")
        message: dict[str, Any] = {
            "type": "frame",
            "image": image,
            "done": bool(done),
            "asks": bool(asks and feedback),
            **self._state(),
        }
        sent = None
        if feedback:
            observation, action, _ = self.recent_steps.get_step(step)
            sent = (step, action)  # (labels for it are accepted once the frame goes to a page)
            message.update(step=step, action=action, action_name=self.action_names[action], observation=_jsonable(observation))
        else:
            message.update(step=step, action=None, action_name=None, observation=None)
        self._last_frame, self._last_sent = message, sent
        server.publish_frame(message, sent)
