"""
``consistency="auto"``: each trainer's consistency C (how often their labels are right) estimated online from the
labels, by expectation-maximisation over *repeated labels*, as Dawid and Skene estimate annotators' error rates from
items that several annotators labelled.

A person is not asked twice about one state, but an agent visits nearly the same state again and again: each new
label is paired with the (at most ``neighbours``) earlier labels of the same action on the nearest observations,
within ``radius`` (the root-mean-square difference per dimension of the observations standardised by the labelled
ones' mean and standard deviation). Two labels of one pair are taken as two labels of one item, whose action is
optimal or not for both. E-step: the posterior probability that a pair's action is optimal, from the rate of
optimal actions and its two labels, each right with its trainer's consistency. M-step: ``C_k`` is the expected
fraction of trainer ``k``'s paired labels that are right, with a prior of ``prior_strength`` labels at ``prior``;
the rate of optimal actions is the mean posterior. For one trainer this is the moment ``2 a - 1 = (2 C - 1) ** 2``,
``a`` the rate at which paired labels agree; several trainers' pairs with one another tell them apart.

Why not judge labels by the feedback ensemble's prediction (the first design): on the Reacher that prediction is
weak and over-confident, so the labels that disagree with it were blamed on the teacher and the estimates fell to
0.63-0.64 at P = 0.75 (two runs of 10,000 labels; the pairs give 0.75 and 0.71 on the same labels). The pairs
assume only that nearly the same observation has nearly the same optimal actions: pairs whose actions differ in
truth (near the oracle's threshold) make the labels look less consistent than they are, so a larger ``radius``
biases the estimates down and a smaller one leaves fewer pairs.

One trainer alone who is wrong more often than right cannot be told from one who is right as often (their pairs
agree as often): the EM keeps such a trainer on the side of its prior. With several trainers, one whose labels
disagree with the others' on the same states gets an estimate below 0.5 and is flagged, and treated as uninformative.
"""

import warnings
from typing import Any

import numpy as np

from sb3_policy_shaping.checks import check_consistency_prior, check_positive, check_positive_int

#: The estimate used in the posterior is kept inside [EPSILON, 1 - EPSILON]; the one used in the loss inside
#: [0.5, 1 - EPSILON] (a trainer found worse than chance is taken as uninformative, not learnt from in reverse)
EPSILON = 1e-3
#: New labels whose neighbours are searched at once (bounds the distance matrix)
SEARCH_CHUNK = 512
#: Where EM starts for a trainer paired for the first time, if the prior is lower
EM_START = 0.75
#: EM stops when no estimate moves by more than this, or after so many steps
TOLERANCE = 1e-6
MAX_ITERATIONS = 200


def pair_posterior(
    first_labels: np.ndarray,
    second_labels: np.ndarray,
    first_consistency: np.ndarray,
    second_consistency: np.ndarray,
    optimal_rate: float,
) -> np.ndarray:
    """
    The probability that the action of each pair of labels is optimal, given the rate of optimal actions and the
    two labels (the E-step, Bayes' rule): each label is right with its trainer's consistency.

    :param first_labels: the first label of each pair, 0 or 1
    :param second_labels: the second label of each pair, 0 or 1
    :param first_consistency: the consistency of each first label's trainer, in (0, 1)
    :param second_consistency: the consistency of each second label's trainer, in (0, 1)
    :param optimal_rate: the prior probability that an action is optimal, in (0, 1)
    """
    first_says = np.where(first_labels > 0.5, first_consistency, 1.0 - first_consistency)
    second_says = np.where(second_labels > 0.5, second_consistency, 1.0 - second_consistency)
    optimal = optimal_rate * first_says * second_says
    not_optimal = (1.0 - optimal_rate) * (1.0 - first_says) * (1.0 - second_says)
    return optimal / np.maximum(optimal + not_optimal, 1e-300)


def neighbour_pairs(
    observations: np.ndarray, actions: np.ndarray, start: int, radius: float, neighbours: int
) -> tuple[np.ndarray, np.ndarray]:
    """
    Each label from index ``start`` on paired with the (at most ``neighbours``) nearest earlier labels of the same
    action, within ``radius``.

    :param observations: the labels' observations, flat (one row per label), in the buffer's order
    :param actions: their actions
    :param start: the first label whose neighbours are searched
    :param radius: the largest root-mean-square difference per dimension, after standardising each dimension by
        the labels' mean and standard deviation
    :param neighbours: the most pairs per new label
    :return: the later and the earlier label of each pair (indices)
    """
    observations = np.asarray(observations, dtype=np.float64).reshape(len(actions), -1)
    dimensions = observations.shape[1]
    scale = observations.std(axis=0) + 1e-8
    standardised = (observations - observations.mean(axis=0)) / scale
    limit = radius**2 * max(dimensions, 1)
    later: list[np.ndarray] = []
    earlier: list[np.ndarray] = []
    for action in np.unique(actions[start:]):
        same = np.flatnonzero(actions == action)
        new = same[same >= start]
        for chunk in range(0, len(new), SEARCH_CHUNK):
            rows = new[chunk : chunk + SEARCH_CHUNK]
            candidates = same[same < rows[-1]]
            if not len(candidates):
                continue
            distances = ((standardised[rows, None, :] - standardised[None, candidates, :]) ** 2).sum(axis=2)
            distances[candidates[None, :] >= rows[:, None]] = np.inf  # only earlier labels
            keep = min(neighbours, len(candidates))
            nearest = np.argpartition(distances, keep - 1, axis=1)[:, :keep]
            close = np.take_along_axis(distances, nearest, axis=1) <= limit
            later.append(np.repeat(rows, keep)[close.reshape(-1)])
            earlier.append(candidates[nearest][close])
    if not later:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(later).astype(np.int64), np.concatenate(earlier).astype(np.int64)


class ConsistencyEstimator:
    """
    Online EM estimates of the consistency of each trainer (indexed as the feedback buffer's ``trainer_names``), from
    the pairs of labels of one action on nearly the same observation (see the module's docstring).

    :param prior: the consistency assumed before any label, in [0.5, 1)
    :param prior_strength: how many labels the prior weighs (> 0)
    :param radius: how close two observations must be for their labels to pair (the root-mean-square difference
        per dimension of the standardised observations, > 0)
    :param neighbours: the most earlier labels each new label pairs with (>= 1)
    :param min_labels: paired labels of a trainer before its estimate is used in the loss and judged (>= 1)
    """

    def __init__(
        self,
        prior: float = 0.8,
        prior_strength: float = 20.0,
        radius: float = 0.1,
        neighbours: int = 5,
        min_labels: int = 200,
    ) -> None:
        self.prior = check_consistency_prior(prior)
        self.prior_strength = check_positive(prior_strength, "prior_strength")
        self.radius = check_positive(radius, "radius")
        self.neighbours = check_positive_int(neighbours, "neighbours")
        self.min_labels = check_positive_int(min_labels, "min_labels")
        #: The labels whose neighbours have been searched (the first ``n_searched`` of the buffer)
        self.n_searched = 0
        #: Each pair's later and earlier label (indices in the buffer)
        self.later = np.zeros(0, dtype=np.int64)
        self.earlier = np.zeros(0, dtype=np.int64)
        #: The estimated rate of optimal actions among the paired labels
        self.optimal_rate = 0.5
        self._estimates = np.zeros(0)
        self._counts = np.zeros(0, dtype=np.int64)
        self.warned: set[int] = set()

    def __setstate__(self, state: dict[str, Any]) -> None:
        if "predictions" in state:  # saved by 0.x before the pairs: its estimates stay, the pairs are searched anew
            for name in ("predictions", "trained_on", "burn_in"):
                state.pop(name, None)
            state.update(radius=0.1, neighbours=5, n_searched=0, optimal_rate=0.5)
            state.update(later=np.zeros(0, dtype=np.int64), earlier=np.zeros(0, dtype=np.int64))
        self.__dict__.update(state)

    def __len__(self) -> int:
        return self.n_searched

    @property
    def n_pairs(self) -> int:
        """How many pairs of labels the estimates come from."""
        return len(self.later)

    def add_labels(self, observations: np.ndarray, actions: np.ndarray) -> None:
        """
        Pair the labels that came after those already searched (in the buffer's order) with their neighbours.

        :param observations: every label's observation so far, flat (one row per label), in the buffer's order
        :param actions: every label's action so far
        """
        actions = np.asarray(actions).reshape(-1)
        if len(actions) <= self.n_searched:
            return
        later, earlier = neighbour_pairs(observations, actions, self.n_searched, self.radius, self.neighbours)
        self.later = np.concatenate([self.later, later])
        self.earlier = np.concatenate([self.earlier, earlier])
        self.n_searched = len(actions)

    def reset(self) -> None:
        """Forget the pairs (another feedback buffer), keeping the estimates as the new starting point."""
        self.n_searched = 0
        self.later = np.zeros(0, dtype=np.int64)
        self.earlier = np.zeros(0, dtype=np.int64)

    def estimates(self, n_trainers: int | None = None) -> np.ndarray:
        """The current estimate of each trainer's consistency (the prior for a trainer with no label yet)."""
        if n_trainers is not None and n_trainers > len(self._estimates):
            extra = n_trainers - len(self._estimates)
            self._estimates = np.concatenate([self._estimates, np.full(extra, self.prior)])
            self._counts = np.concatenate([self._counts, np.zeros(extra, dtype=np.int64)])
        return self._estimates.copy()

    def pooled_estimate(self) -> float:
        """The estimate over every trainer's labels together (weighted by their numbers of paired labels)."""
        if not self._counts.sum():
            return self.prior
        return float((self._estimates * self._counts).sum() / self._counts.sum())

    def loss_consistency(self, trainers: np.ndarray) -> np.ndarray:
        """
        The consistency of each label's trainer to use in the loss: the estimate, at least 0.5, once ``min_labels``
        of the trainer's labels are paired; the prior before.
        """
        trainers = np.asarray(trainers, dtype=np.int64)
        estimates = self.estimates(int(trainers.max()) + 1 if len(trainers) else None)
        used = np.where(self._counts >= self.min_labels, np.clip(estimates, 0.5, 1.0 - EPSILON), self.prior)
        return used[trainers]

    def update(self, trainers: np.ndarray, labels: np.ndarray, iterations: int | None = None) -> None:
        """
        EM steps over every pair of labels found so far, from the last estimates (for a trainer paired for the first
        time: from ``max(prior, EM_START)``, as EM cannot leave C = 0.5, where every pair's posterior is the rate).

        :param trainers: each label's trainer (an index), for the first ``len(self)`` labels or more
        :param labels: the labels, 0 or 1, same length
        :param iterations: EM steps, each from the estimates of the last; ``None``: until no estimate moves by more
            than ``TOLERANCE`` (at most ``MAX_ITERATIONS``)
        """
        trainers = np.asarray(trainers, dtype=np.int64).reshape(-1)
        labels = np.asarray(labels, dtype=np.float64).reshape(-1)
        if not self.n_searched:
            return
        self.estimates(int(trainers[: self.n_searched].max()) + 1)
        n_trainers = len(self._estimates)
        later_trainers, earlier_trainers = trainers[self.later], trainers[self.earlier]
        later_labels, earlier_labels = labels[self.later], labels[self.earlier]
        counts = np.bincount(later_trainers, minlength=n_trainers) + np.bincount(earlier_trainers, minlength=n_trainers)
        first_paired = (counts > 0) & (self._counts[:n_trainers] == 0)
        self._estimates[first_paired] = max(self.prior, EM_START)
        self._counts = counts
        if not self.n_pairs:
            return
        pseudo_right = self.prior_strength * self.prior
        for _ in range(MAX_ITERATIONS if iterations is None else iterations):
            last = self._estimates
            current = np.clip(self._estimates, EPSILON, 1.0 - EPSILON)
            rate = float(np.clip(self.optimal_rate, EPSILON, 1.0 - EPSILON))
            posterior = pair_posterior(later_labels, earlier_labels, current[later_trainers], current[earlier_trainers], rate)
            right = np.bincount(
                later_trainers, weights=np.where(later_labels > 0.5, posterior, 1.0 - posterior), minlength=n_trainers
            ) + np.bincount(
                earlier_trainers, weights=np.where(earlier_labels > 0.5, posterior, 1.0 - posterior), minlength=n_trainers
            )
            self._estimates = (right + pseudo_right) / (self._counts + self.prior_strength)
            self.optimal_rate = float(posterior.mean())
            if self.pooled_estimate() < 0.5:
                # Flipping every label's meaning fits the pairs as well: take the side where the trainers, all
                # together, are right more often than wrong
                self._estimates = 1.0 - self._estimates
                self.optimal_rate = 1.0 - self.optimal_rate
            if iterations is None and np.abs(self._estimates - last).max() <= TOLERANCE:
                break

    def check_better_than_chance(self, names: list[str]) -> list[str]:
        """
        Warn (once per trainer) about the trainers whose estimate fell below 0.5 after ``min_labels`` paired labels:
        their labels agree with the other labels of the same states less often than chance (an adversarial or
        confused trainer), so they are treated as carrying no information (C = 0.5 in the loss) instead of being
        learnt from in reverse.

        :param names: the trainers' names, by index
        :return: the messages of the new warnings
        """
        estimates = self.estimates(len(names))
        messages = []
        for index, name in enumerate(names):
            if index not in self.warned and self._counts[index] >= self.min_labels and estimates[index] < 0.5:
                self.warned.add(index)
                message = (
                    f"consistency='auto': the labels of trainer {name!r} agree with the other labels of the same states "
                    f"less often than chance (estimated C = {estimates[index]:.3f} < 0.5): an adversarial or confused "
                    "trainer; their labels are treated as uninformative (C = 0.5 in the loss)"
                )
                warnings.warn(message)
                messages.append(message)
        return messages
