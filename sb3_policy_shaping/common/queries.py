"""
Active queries: which steps of the feedback period the teacher is asked about, within a budget of labels.

- ``"every_step"``: every step (the paper's protocol), until the budget (if any) is spent;
- ``"random"``: ``budget`` steps drawn uniformly from the feedback period, without replacement;
- ``"uncertainty"``: the steps where the feedback ensemble knows least about the action taken (its heads'
  disagreement there, from the forward pass acting has made), spread over the period: the period is cut into
  ``budget`` blocks of equal length and one step of each block is asked about, chosen online as in the secretary
  problem (the first step, after the first ``1/e`` of the block, whose score beats every score seen in the block so
  far; the block's last step if none does). The first ``warmup`` of the blocks, and any block whose scores are not
  there (before the ensemble's first training), get a step drawn at random. Scores that drift as the ensemble
  learns are only compared within a block, a few steps apart.
"""

import math
from typing import Any

import numpy as np

from sb3_policy_shaping.checks import check_choice, check_non_negative_int, check_positive_int, check_probability
from sb3_policy_shaping.common.shaping import head_probabilities

QUERY_STRATEGIES = ("every_step", "random", "uncertainty")
#: ``feedback_query="auto"``: every step without a budget, else the budget's measured choice (``budget_choice``)
AUTO = "auto"


def budget_choice(budget: int | None, uncertainty: bool = True) -> dict[str, Any]:
    """
    What ``feedback_query="auto"`` does: without a budget, the paper's every-step protocol; with one, the way to
    spend it that ``benchmarks/feedback_efficiency.py`` measured best (docs: "Feedback efficiency"): the steps where
    the ensemble's heads disagree most (``"uncertainty"``, with its bootstrap views) where the algorithm has an
    ensemble, else steps drawn at random. None of the settings that learn from unlabelled data
    (``feedback_representation``, ``feedback_pseudo_labels``) is among them: none was measured to help.

    :param budget: the number of labels of the feedback period (``None``: every step)
    :param uncertainty: whether the algorithm can ask by uncertainty (Deep Policy Shaping can, DQN-TAMER cannot)
    :return: the settings by name (``feedback_query`` always among them)
    """
    if budget is None:
        return {"feedback_query": "every_step"}
    return {"feedback_query": "uncertainty" if uncertainty else "random"}


def disagreement(outputs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """
    The score of ``"uncertainty"``: how much the feedback ensemble's heads disagree on each row's action, the
    standard deviation of their probabilities that it is optimal.

    :param outputs: the ensemble's logits, shape (batch, n_heads, n_actions)
    :param actions: one action per row, shape (batch,)
    :return: shape (batch,)
    """
    actions = np.asarray(actions).reshape(-1)
    return head_probabilities(outputs[np.arange(len(actions)), :, actions]).std(axis=1)


def check_query_settings(
    strategy: str,
    budget: int | None,
    period: int,
    query_name: str = "feedback_query",
    budget_name: str = "feedback_budget",
    allow_auto: bool = False,
) -> tuple[str, int | None]:
    """
    A query strategy and a budget of labels for a feedback period of ``period`` steps, checked.

    :param query_name: the name of the strategy's parameter in the error messages (a callback's: ``query``)
    :param budget_name: the name of the budget's parameter in the error messages (a callback's: ``budget``)
    :param allow_auto: whether ``"auto"`` is accepted (an algorithm's ``feedback_query``, resolved by ``budget_choice``)
    :return: the strategy and the budget (``None``: no limit)
    """
    strategy = check_choice(strategy, query_name, (*QUERY_STRATEGIES, AUTO) if allow_auto else QUERY_STRATEGIES)
    if budget is not None:
        budget = check_positive_int(budget, budget_name)
        if budget > period:
            raise ValueError(
                f"{budget_name} must be at most the feedback period (feedback_stop = {period} steps), got {budget}"
            )
    elif strategy not in ("every_step", AUTO):
        raise ValueError(f"{budget_name}: {query_name}={strategy!r} needs a budget of queries (1 to feedback_stop = {period})")
    return strategy, budget


class QuerySchedule:
    """
    Decides, step by step, which steps of the feedback period ``[0, period)`` the teacher is asked about.

    :param strategy: one of ``QUERY_STRATEGIES``
    :param budget: the number of queries over the period (``None``: no limit, only with ``"every_step"``)
    :param period: the feedback period, in time steps (``feedback_stop``)
    :param seed: seed of the random choices
    :param warmup: the fraction of the budget asked at random before ``"uncertainty"`` uses its scores, in [0, 1]
    """

    def __init__(
        self,
        strategy: str = "every_step",
        budget: int | None = None,
        period: int = 10_000,
        seed: int | None = None,
        warmup: float = 0.1,
    ) -> None:
        self.period = check_non_negative_int(period, "feedback_stop")
        self.strategy, self.budget = check_query_settings(strategy, budget, max(self.period, 1))
        self.warmup = check_probability(warmup, "warmup", "a fraction of the budget")
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        """Start the period again: nothing asked, the whole budget left."""
        self.rng = np.random.default_rng(self.seed)
        #: Queries made so far
        self.queries = 0
        self._chosen = np.zeros(0, dtype=np.int64)
        if self.strategy == "random":
            self._chosen = np.sort(self.rng.choice(self.period, size=self.budget, replace=False))
        self._block = -1  # the block of "uncertainty" being decided
        self._block_best = -math.inf
        self._block_done = False
        self._block_random_position = 0

    @property
    def budget_left(self) -> int | None:
        """Queries left in the budget (``None``: no limit)."""
        return None if self.budget is None else self.budget - self.queries

    def select(self, timesteps: np.ndarray, scores: np.ndarray | None = None) -> np.ndarray:
        """
        Which of the steps ``timesteps`` (those of one ``env.step``, in the feedback period) to ask about.

        :param timesteps: the steps' time steps
        :param scores: with ``"uncertainty"``: how little the ensemble knows about each step's action (higher: less);
            ``None`` when there are none (the ensemble has not been trained yet): then the steps are drawn at random
        :return: a boolean mask over ``timesteps``; never more ``True`` than the budget left
        """
        timesteps = np.asarray(timesteps, dtype=np.int64).reshape(-1)
        if self.strategy == "every_step":
            asked = np.ones(len(timesteps), dtype=bool)
            if self.budget is None:  # (the paper's protocol: every step asked, nothing to cap or sum up)
                self.queries += len(timesteps)
                return asked
        elif self.strategy == "random":
            position = np.searchsorted(self._chosen, timesteps)
            asked = (position < len(self._chosen)) & (self._chosen[np.minimum(position, len(self._chosen) - 1)] == timesteps)
        else:
            asked = self._select_uncertain(timesteps, scores)
        if self.budget is not None:
            left = self.budget - self.queries
            if asked.sum() > left:
                asked[np.flatnonzero(asked)[left:]] = False
        self.queries += int(asked.sum())
        return asked

    def _block_bounds(self, block: int) -> tuple[int, int]:
        assert self.budget is not None
        return -(-block * self.period // self.budget), -(-(block + 1) * self.period // self.budget)

    def _select_uncertain(self, timesteps: np.ndarray, scores: np.ndarray | None) -> np.ndarray:
        assert self.budget is not None
        asked = np.zeros(len(timesteps), dtype=bool)
        for index, timestep in enumerate(timesteps.tolist()):
            block = min(timestep * self.budget // self.period, self.budget - 1)
            start, end = self._block_bounds(block)
            if block != self._block:
                self._block, self._block_best, self._block_done = block, -math.inf, False
                self._block_random_position = int(self.rng.integers(start, end))
            if self._block_done:
                continue
            if scores is None or block < self.warmup * self.budget:
                ask = timestep >= self._block_random_position
            else:
                score = float(scores[index])
                observing = timestep - start < (end - start) / math.e
                ask = (not observing and score > self._block_best) or timestep >= end - 1
                self._block_best = max(self._block_best, score)
            if ask:
                asked[index] = True
                self._block_done = True
        return asked


def check_callback_queries(query: str | None, budget: int | None, feedback_stop: int) -> None:
    """
    The ``query`` and ``budget`` of a feedback callback (``None``, ``None``: the model's), checked before training.

    :raises ValueError: naming ``query`` or ``budget``: a budget without a query strategy, an unknown strategy, a
        budget that is not an integer in [1, ``feedback_stop``], or a strategy other than ``"every_step"`` without one
    """
    if query is None:
        if budget is not None:
            raise ValueError("budget: give the query strategy too (query='every_step', 'random' or 'uncertainty')")
        return
    check_query_settings(query, budget, feedback_stop, query_name="query", budget_name="budget")


def choose_schedule(
    model: Any, query: str | None, budget: int | None, feedback_stop: int, current: QuerySchedule | None
) -> QuerySchedule:
    """
    The query schedule of a feedback callback: the model's if the callback asks for the same thing (its ``query``
    and ``budget``, ``None`` for the model's, over its ``feedback_stop``), else the callback's ``current`` one if it
    fits (kept for a continued ``learn()``, which goes on spending its budget), else a new one.

    :param model: the algorithm (with ``feedback_query``, ``feedback_budget``, ``query_schedule``, ``seed``)
    :raises ValueError: naming ``query``, for ``"uncertainty"`` with a model that has no feedback ensemble
    """
    if query is None:
        query, budget = model.feedback_query, model.feedback_budget
    wanted = (query, budget, feedback_stop)

    def fits(schedule: QuerySchedule | None) -> bool:
        return schedule is not None and (schedule.strategy, schedule.budget, schedule.period) == wanted

    schedule = model.query_schedule if fits(model.query_schedule) else current
    if schedule is None or not fits(schedule):
        seed = getattr(model, "seed", None)
        schedule = QuerySchedule(query, budget, feedback_stop, seed=None if seed is None else seed + 1)
    if schedule.strategy == "uncertainty" and not getattr(model, "uncertainty_queries", False):
        raise ValueError(f"query: {type(model).__name__} has no feedback ensemble to choose queries by uncertainty")
    return schedule
