"""The two callbacks of the feedback protocol (section 3.4): a teacher labels steps, the feedback network trains."""

from collections.abc import Iterator, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from sb3_policy_shaping import paper
from sb3_policy_shaping.checks import check_non_negative_int, check_positive_int
from sb3_policy_shaping.common.feedback_buffer import FeedbackBuffer, are_binary
from sb3_policy_shaping.common.queries import QuerySchedule, check_callback_queries, choose_schedule
from sb3_policy_shaping.common.recent_steps import RecentSteps
from sb3_policy_shaping.teachers.base import (
    Teacher,
    advice_labels,
    as_teacher,
    check_teacher_observation_space,
    gives_advice,
)


@runtime_checkable
class FeedbackLearner(Protocol):
    """
    What the feedback callbacks need of an algorithm (``PolicyShapingDQN``, ``PolicyShapingQRDQN`` and
    ``TamerDQN`` have it, through ``FeedbackMixin``).
    """

    observation_space: spaces.Space
    feedback_buffer: FeedbackBuffer
    feedback_stop: int
    feedback_gradient_steps_after_stop: int | None
    feedback_query: str
    feedback_budget: int | None
    query_schedule: QuerySchedule

    def current_observations(self) -> np.ndarray | dict[str, np.ndarray]:
        """The observations the actions of the current step were taken in, as the environment gave them."""
        ...

    def train_feedback(self, gradient_steps: int | None = None, batch_size: int | None = None) -> float | None:
        """Train the feedback network on the feedback buffer; ``None`` if there is no feedback yet."""
        ...

    def query_scores(self) -> np.ndarray | None:
        """How little the model knows about the current step's action in each environment; ``None``: nothing."""
        ...


class FeedbackCallback(BaseCallback):
    """A callback of an algorithm that learns from feedback: ``self.learner`` is the model, checked at the start."""

    learner: FeedbackLearner

    def _init_callback(self) -> None:
        if not isinstance(self.model, FeedbackLearner):
            raise TypeError(
                f"{type(self).__name__} needs an algorithm that learns from feedback "
                f"(PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN), got {type(self.model).__name__}"
            )
        self.learner = self.model


class LabelingCallback(FeedbackCallback):
    """
    A source of labels: it keeps the most recent steps (``recent_steps``: ``history`` steps of every environment)
    and hands its labels to the model through ``deliver_labels``, whenever they come: for the step they are about,
    or later. Every source (a simulated teacher, a person in a browser, a recorded log) goes through it, so the
    feedback buffer and the training of the feedback network never need to know where a label came from.

    :param history: how many of the most recent steps of each environment are kept for late labels (>= 1)
    :param verbose: verbosity level
    """

    recent_steps: RecentSteps

    def __init__(self, history: int = 1, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.history = check_positive_int(history, "history")

    def _init_callback(self) -> None:
        super()._init_callback()
        self.recent_steps = RecentSteps(self.learner.observation_space, self.history * self.training_env.num_envs)

    def on_learn_exit(self) -> None:
        """
        Called by the algorithm when ``learn()`` returns or raises (SB3 calls ``on_training_end`` only when it
        returns): a source that holds something for the run (a server, an open log) lets it go here.
        """

    def record_current_step(self) -> np.ndarray:
        """Keep the step that just happened (to call in ``_on_step``); return its time steps, one per environment."""
        n_envs = self.training_env.num_envs
        actions = np.asarray(self.locals["actions"]).reshape(n_envs)
        return self.recent_steps.record(self.num_timesteps - n_envs, self.learner.current_observations(), actions)

    def deliver_labels(
        self,
        timesteps: np.ndarray,
        actions: np.ndarray,
        labels: np.ndarray,
        trainer: str | Sequence[str] = "teacher",
        weights: np.ndarray | None = None,
    ) -> np.ndarray:
        """
        Store labels about recent steps in the model's feedback buffer, each with the observation of its own step.

        :param timesteps: the time step each label is about
        :param actions: the action each label is about (the one taken, or another one: advice)
        :param labels: 1 (optimal), 0 (not optimal) or NaN (no label: skipped)
        :param trainer: who gave the labels: one name for all, or one name per label
        :param weights: how much each label counts, in (0, 1] (``None``: 1 each): the probability that a key press
            was about that step (see ``FeedbackBuffer.add``)
        :return: which labels were stored: not those without a label, about a step no longer kept (see ``history``)
            or about an action outside the action space
        """
        timesteps = np.asarray(timesteps, dtype=np.int64).reshape(-1)
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        labels = np.asarray(labels, dtype=np.float32).reshape(-1)
        if not len(timesteps) == len(actions) == len(labels):
            raise ValueError(f"got {len(timesteps)} time steps, {len(actions)} actions and {len(labels)} labels")
        trainers = None
        if not isinstance(trainer, str):
            trainers = np.asarray([str(name) for name in trainer], dtype=object)
            if len(trainers) != len(labels):
                raise ValueError(f"trainer: got {len(trainers)} trainer names for {len(labels)} labels")
        if weights is not None:
            weights = np.asarray(weights, dtype=np.float32).reshape(-1)
            if len(weights) != len(labels):
                raise ValueError(f"weights: got {len(weights)} weights for {len(labels)} labels")
        given = ~np.isnan(labels)
        if not are_binary(labels[given]):
            raise ValueError(f"labels must be 0, 1 or NaN (no label), got {np.unique(labels[given]).tolist()}")
        n_actions = int(self.learner.feedback_buffer.action_space.n)
        stored = given & self.recent_steps.contains(timesteps) & (actions >= 0) & (actions < n_actions)
        if stored.any():
            observations, _, _ = self.recent_steps.get(timesteps[stored])
            buffer = self.learner.feedback_buffer
            stored_weights = None if weights is None else weights[stored]
            if isinstance(trainer, str):
                buffer.add(observations, actions[stored], labels[stored], timesteps[stored], trainer, stored_weights)
            else:
                # One add per run of labels by the same trainer: the buffer keeps the labels' order
                assert trainers is not None
                names = trainers[stored]
                starts = [0, *np.flatnonzero(names[1:] != names[:-1]) + 1, len(names)]
                for start, end in zip(starts[:-1], starts[1:]):
                    part = slice(start, end)
                    if isinstance(observations, dict):
                        part_observations: np.ndarray | dict[str, np.ndarray] = {
                            key: value[part] for key, value in observations.items()
                        }
                    else:
                        part_observations = observations[part]
                    buffer.add(
                        part_observations,
                        actions[stored][part],
                        labels[stored][part],
                        timesteps[stored][part],
                        names[start],
                        None if stored_weights is None else stored_weights[part],
                    )
        return stored


class TeacherFeedbackCallback(LabelingCallback):
    """
    Asks a teacher about the (observation, action) of the environment steps from step 0 until ``feedback_stop``
    and stores its labels in the model's feedback buffer (``deliver_labels``); a teacher may abstain on a step
    (a NaN label: nothing is stored). Which steps it is asked about is the model's ``feedback_query`` within its
    ``feedback_budget`` (every step by default, as in the paper), or this callback's ``query`` and ``budget``.

    The teacher sees the observation the action was taken in, as the environment gave it (before
    ``VecNormalize``). With several environments every environment's step is labelled.

    A teacher whose labels arrive late (one with a ``delays(n)`` method, such as ``DelayedTeacher``: the delay, in
    steps, of each of the ``n`` labels it has just given) is answered the way a person is: each label waits until
    its arrival step and is then credited to the step ``credit_delay`` steps before its arrival, with that step's
    observation and action. A right guess (``credit_delay`` equal to the delay) puts each label on the step it
    judged; a wrong one puts it on another step. Labels keep arriving after ``feedback_stop``; those that would
    arrive after training ends are dropped. A teacher with a ``last_trainers`` attribute (``TeacherPanel``) names
    the trainer of each label of its last call, and each label is recorded under its trainer. A teacher with an
    ``advise(observations)`` method (``AdviceTeacher``, and the wrappers and panels holding one) names an action on
    some of the steps asked about: it is stored as the label "optimal" of that action, and the label "not optimal" of
    each other action at the teacher's ``advice_others_weight`` (none at 0), at once, under the trainer of the step.

    Logs ``feedback/labels`` (labels received so far), ``feedback/queries`` (steps asked about so far),
    ``feedback/budget_left`` (queries left in the budget, if there is one), ``feedback/positive_rate`` (fraction
    of the labels that are positive) and ``feedback/teacher_agreement`` (fraction of the actions taken since the
    last log that the teacher called optimal, over the last ``agreement_window`` labels).

    :param teacher: a ``Teacher`` (``label(observations, actions) -> labels``) or a callable with that signature
    :param feedback_stop: number of time steps after which the teacher stops giving feedback (>= 0)
    :param agreement_window: number of most recent labels ``feedback/teacher_agreement`` is computed over
    :param credit_delay: the agent's guess of a late teacher's delay, in steps of an environment (>= 0): a label
        that arrives at step ``t`` is credited to step ``t - credit_delay``; the steps kept (``history``) are
        ``credit_delay + 1``
    :param query: which steps to ask about (``"every_step"``, ``"random"``, ``"uncertainty"``); ``None``: the
        model's ``feedback_query`` and ``feedback_budget``
    :param budget: the number of queries in the feedback period, with ``query`` (``None``: no limit)
    :param verbose: verbosity level
    """

    def __init__(
        self,
        teacher: Teacher | Any,
        feedback_stop: int = paper.FEEDBACK_STOP,
        agreement_window: int = 1000,
        verbose: int = 0,
        credit_delay: int = 0,
        query: str | None = None,
        budget: int | None = None,
    ) -> None:
        self.credit_delay = check_non_negative_int(credit_delay, "credit_delay")
        super().__init__(history=self.credit_delay + 1, verbose=verbose)
        self.agreement_window = check_positive_int(agreement_window, "agreement_window")
        self.teacher = as_teacher(teacher)
        self.feedback_stop = check_non_negative_int(feedback_stop, "feedback_stop")
        check_callback_queries(query, budget, self.feedback_stop)
        self.query, self.budget = query, budget
        #: Which steps the teacher is asked about (the model's schedule, or this callback's own)
        self.query_schedule: QuerySchedule | None = None
        #: The name its labels are recorded under: the teacher's ``name`` if it has one, else its class name
        self.trainer_name = str(getattr(self.teacher, "name", None) or type(self.teacher).__name__)
        # A late teacher's delays
        self._delays = getattr(self.teacher, "delays", None)
        # A teacher that also names the optimal action (an AdviceTeacher, a wrapper or a panel holding one); its
        # advice is delivered at once, also from a late teacher
        self._advise = self.teacher.advise if gives_advice(self.teacher) else None  # type: ignore[attr-defined]
        #: Labels on their way: arrival time step -> [(label, trainer), ...]
        self.pending: dict[int, list[tuple[float, str]]] = {}

    def _init_callback(self) -> None:
        super()._init_callback()
        check_teacher_observation_space(self.teacher, self.learner.observation_space)
        self.pending = {}
        self.query_schedule = choose_schedule(self.learner, self.query, self.budget, self.feedback_stop, self.query_schedule)

    def _on_training_start(self) -> None:
        assert self.query_schedule is not None
        if self.num_timesteps == 0:  # a new run (not learn(reset_num_timesteps=False)): the whole budget again
            self.query_schedule.reset()

    def _trainers(self) -> str | Sequence[str]:
        # (a teacher that names the trainer of each label of its last call: a panel)
        last_trainers = getattr(self.teacher, "last_trainers", None)
        return self.trainer_name if last_trainers is None else list(last_trainers)

    def _on_step(self) -> bool:
        n_envs = self.training_env.num_envs
        first_step = self.num_timesteps - n_envs
        if first_step >= self.feedback_stop and not self.pending:
            return True
        model = self.learner
        schedule = self.query_schedule
        assert schedule is not None
        steps = self.record_current_step()
        if first_step < self.feedback_stop:
            selected = steps < self.feedback_stop
            scores = model.query_scores() if schedule.strategy == "uncertainty" else None
            asked = schedule.select(steps[selected], None if scores is None else scores[selected])
            asked_steps = steps[selected][asked]
            if len(asked_steps):
                observations, actions, _ = self.recent_steps.get(asked_steps)
                labels = np.asarray(self.teacher.label(observations, actions), dtype=np.float32).reshape(-1)
                trainers = self._trainers()
                if self._delays is None:
                    self.deliver_labels(asked_steps, actions, labels, trainer=trainers)
                else:
                    self._send(asked_steps, labels, n_envs)
                if self._advise is not None:
                    self._deliver_advice(asked_steps, self._advise(observations), trainers)
        if self._delays is not None:
            self._arrive(steps, n_envs)
        buffer = model.feedback_buffer
        self.logger.record("feedback/labels", len(buffer))
        self.logger.record("feedback/queries", schedule.queries)
        if schedule.budget is not None:
            self.logger.record("feedback/budget_left", schedule.budget_left)
        self.logger.record("feedback/positive_rate", buffer.positive_rate)
        self.logger.record("feedback/teacher_agreement", buffer.recent_positive_rate(self.agreement_window))
        if self.verbose >= 1 and steps[-1] + 1 >= self.feedback_stop and first_step < self.feedback_stop:
            print(f"Feedback stopped at {self.feedback_stop} steps: {len(model.feedback_buffer)} labels received")
        return True

    def _deliver_advice(self, steps: np.ndarray, advice: Any, trainers: str | Sequence[str]) -> None:
        """Store a teacher's advice about ``steps`` (an action each, -1: none) as the label "optimal" of that action and,
        at the teacher's ``advice_others_weight``, the label "not optimal" of each other action."""
        n_actions = int(self.learner.feedback_buffer.action_space.n)
        named = np.asarray(advice).reshape(-1)
        integers = np.issubdtype(named.dtype, np.integer)
        if len(named) != len(steps) or not integers or ((named < -1) | (named >= n_actions)).any():
            raise ValueError(
                f"advice: teacher.advise must return one action per step, an integer in [-1, {n_actions}) (-1: no "
                f"advice), got {named.tolist()[:10]} for {len(steps)} steps"
            )
        given = np.flatnonzero(named >= 0)
        if not len(given):
            return
        others_weight = float(getattr(self.teacher, "advice_others_weight", 0.0))
        stored = advice_labels(named[given], n_actions, others_weight)
        labelled = given[stored.rows]
        weights = stored.weights if others_weight > 0.0 else None
        names = trainers if isinstance(trainers, str) else [trainers[index] for index in labelled]
        self.deliver_labels(steps[labelled], stored.actions, stored.labels, trainer=names, weights=weights)

    def _send(self, steps: np.ndarray, labels: np.ndarray, n_envs: int) -> None:
        """Put a late teacher's labels of ``steps`` on their way (those without a label are dropped at once)."""
        assert self._delays is not None
        delays = np.asarray(self._delays(len(labels)), dtype=np.int64).reshape(-1)
        if len(delays) != len(labels) or (delays < 0).any():
            raise ValueError(f"teacher.delays({len(labels)}) must return {len(labels)} integers >= 0, got {delays}")
        trainers = self._trainers()
        names = [trainers] * len(labels) if isinstance(trainers, str) else list(trainers)
        # A delay counts steps of the label's environment: n_envs time steps each
        arrivals = steps + delays * n_envs
        for arrival, label, name in zip(arrivals.tolist(), labels.tolist(), names):
            if not np.isnan(label):
                self.pending.setdefault(arrival, []).append((label, name))

    def _arrive(self, steps: np.ndarray, n_envs: int) -> None:
        """Deliver the labels that arrive at ``steps``, each credited to the step ``credit_delay`` before it."""
        credited, labels, names = [], [], []
        for step in steps.tolist():
            for label, name in self.pending.pop(step, ()):
                credited.append(step - self.credit_delay * n_envs)
                labels.append(label)
                names.append(name)
        if not credited:
            return
        credited_steps = np.asarray(credited, dtype=np.int64)
        kept = self.recent_steps.contains(credited_steps)  # a step before the first one is not there
        actions = np.zeros(len(credited_steps), dtype=np.int64)
        if kept.any():
            _, actions[kept], _ = self.recent_steps.get(credited_steps[kept])
        self.deliver_labels(credited_steps, actions, np.asarray(labels, dtype=np.float32), trainer=names)


class FeedbackTrainingCallback(FeedbackCallback):
    """
    Trains the model's feedback network every ``train_freq`` time steps from step 0 while feedback comes, and every
    ``train_freq_after_stop`` steps after ``feedback_stop`` (the paper: 10, then 50, after 10,000 steps).
    It does nothing while the feedback buffer is empty.

    :param train_freq: training period, in time steps, while feedback comes (>= 1)
    :param train_freq_after_stop: training period after ``feedback_stop`` (>= 1)
    :param feedback_stop: time step at which feedback stops; ``None`` takes the model's ``feedback_stop``
    :param gradient_steps: gradient steps per training; ``None`` takes the model's ``feedback_gradient_steps``
    :param gradient_steps_after_stop: gradient steps per training after ``feedback_stop``; ``None`` takes the
        model's ``feedback_gradient_steps_after_stop`` if it has one (1 by default, whatever ``gradient_steps``
        says), else the number used while feedback comes
    :param batch_size: minibatch size; ``None`` takes the model's ``feedback_batch_size``
    :param verbose: verbosity level
    """

    def __init__(
        self,
        train_freq: int = paper.FEEDBACK_TRAIN_FREQ,
        train_freq_after_stop: int = paper.FEEDBACK_TRAIN_FREQ_AFTER_STOP,
        feedback_stop: int | None = None,
        gradient_steps: int | None = None,
        batch_size: int | None = None,
        gradient_steps_after_stop: int | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.train_freq = check_positive_int(train_freq, "train_freq")
        self.train_freq_after_stop = check_positive_int(train_freq_after_stop, "train_freq_after_stop")
        self.feedback_stop = None if feedback_stop is None else check_non_negative_int(feedback_stop, "feedback_stop")
        self.gradient_steps = None if gradient_steps is None else check_positive_int(gradient_steps, "gradient_steps")
        self.gradient_steps_after_stop = (
            None
            if gradient_steps_after_stop is None
            else check_positive_int(gradient_steps_after_stop, "gradient_steps_after_stop")
        )
        self.batch_size = None if batch_size is None else check_positive_int(batch_size, "batch_size")
        self.n_trainings = 0
        self._next_training = 0
        # Set by the model when a TeacherFeedbackCallback runs beside this one
        self.teacher_feedback_stop: int | None = None

    @property
    def stop(self) -> int:
        """
        The time step at which feedback stops: this callback's ``feedback_stop`` if given, else that of the
        ``TeacherFeedbackCallback`` that runs beside it, else the model's.
        """
        if self.feedback_stop is not None:
            return self.feedback_stop
        if self.teacher_feedback_stop is not None:
            return self.teacher_feedback_stop
        return self.learner.feedback_stop

    def next_training(self, timestep: int) -> int:
        """The first time step after ``timestep`` at which the feedback network is trained."""
        return next_feedback_training(timestep, self.train_freq, self.train_freq_after_stop, self.stop)

    def _on_training_start(self) -> None:
        # From step 0, or where the schedule was (learn(reset_num_timesteps=False) after a load)
        self._next_training = self.next_training(self.num_timesteps) if self.num_timesteps else 0

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next_training:
            return True
        model = self.learner
        gradient_steps = self.gradient_steps
        if self.num_timesteps > self.stop:
            after_stop = self.gradient_steps_after_stop or model.feedback_gradient_steps_after_stop
            gradient_steps = after_stop or gradient_steps
        if model.train_feedback(gradient_steps, self.batch_size) is not None:
            self.n_trainings += 1
        self._next_training = self.next_training(self.num_timesteps)
        return True


def next_feedback_training(timestep: int, train_freq: int, train_freq_after_stop: int, stop: int) -> int:
    """
    The first time step after ``timestep`` at which the feedback network is trained: every ``train_freq`` steps up
    to ``stop``, then every ``train_freq_after_stop`` steps.
    """
    candidate = (timestep // train_freq + 1) * train_freq
    if candidate <= stop:
        return candidate
    return (max(timestep, stop) // train_freq_after_stop + 1) * train_freq_after_stop


def callbacks_in(callback: BaseCallback | None) -> Iterator[BaseCallback]:
    """Every callback in ``callback``, looking into ``CallbackList``s, in the order SB3 calls them."""
    if callback is None:
        return
    yield callback
    if isinstance(callback, CallbackList):
        for child in callback.callbacks:
            yield from callbacks_in(child)


def find_callback(callback: BaseCallback | None, callback_class: type) -> BaseCallback | None:
    """The first callback of class ``callback_class`` in ``callback`` (looking into ``CallbackList``s)."""
    return next((item for item in callbacks_in(callback) if isinstance(item, callback_class)), None)
