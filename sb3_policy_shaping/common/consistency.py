"""
``consistency="auto"``: each trainer's consistency C (how often their labels are right) estimated online from the
labels, by expectation-maximisation over *repeated labels*, as Dawid and Skene estimate annotators' error rates from
items that several annotators labelled.

A person is not asked twice about one state, but an agent visits nearly the same state again and again: each new
label is paired with the (at most ``neighbours``) earlier labels of the same action on the nearest observations,
within ``radius`` (the root-mean-square difference per dimension of the flat observations, each dimension
standardised by the labelled observations' running mean and standard deviation). The two labels of a pair are taken
as two labels of one item, whose action is optimal for both or for neither. E-step: the posterior probability that
a pair's action is optimal, from the rate of optimal actions and its two labels, each right with its trainer's
consistency. M-step: ``C_k`` is the expected fraction of the ends of trainer ``k``'s pairs that are right, with a
prior worth ``prior_strength`` of the trainer's labels at ``prior``; the rate of optimal actions is the mean
posterior. For one trainer this is the moment ``2 a - 1 = (2 C - 1) ** 2``, ``a`` the rate at which paired labels
agree; the pairs between several trainers tell them apart. The posterior depends only on the two trainers and the
two labels, so the pairs are kept as counts of those (a table of ``trainers x 2 x trainers x 2``): an EM step costs
the same whatever the number of labels.

Labels are not judged by the feedback ensemble's prediction: it is weak and over-confident early on, and would
blame its own mistakes on the teacher. The pairs assume
that nearly the same observation has nearly the same optimal actions, and that a trainer's mistakes on two labels
are independent. Pairs whose actions differ in truth (near the oracle's threshold) make the labels look less
consistent than they are, so a larger ``radius`` biases the estimates down and a smaller one leaves fewer pairs.
Mistakes that come together (the nearest earlier labels are often the previous steps of the same episode, where a
person's attention, or a Boltzmann-rational teacher's hard cases, persist) make them look more consistent.

Flipping the meaning of every label fits the pairs as well as the truth: the side where the trainers, all together,
are right more often than wrong is taken. So a trainer alone who is wrong more often than right cannot be told from
one who is right as often; with several trainers, one whose labels disagree with the others' on the same states gets
an estimate below 0.5, is flagged, and treated as uninformative.
"""

import warnings
from typing import Any

import numpy as np

from sb3_policy_shaping.checks import check_consistency_prior, check_positive, check_positive_int
from sb3_policy_shaping.common.running_moments import RunningMoments

#: The estimate used in the posterior is kept inside [EPSILON, 1 - EPSILON]; the one used in the loss inside
#: [0.5, 1 - EPSILON] (a trainer found worse than chance is taken as uninformative, not learnt from in reverse)
EPSILON = 1e-3
#: The most entries of one block of the distance matrix (new labels x earlier labels of one action)
SEARCH_BLOCK = 2**22
#: Where EM starts for a trainer paired for the first time, if the prior is lower (EM cannot leave C = 0.5, where
#: every pair's posterior is the rate of optimal actions)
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
    observations: np.ndarray,
    actions: np.ndarray,
    start: int,
    radius: float,
    neighbours: int,
    moments: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """
    Each label from index ``start`` on paired with the (at most ``neighbours``) nearest earlier labels of the same
    action, within ``radius``.

    :param observations: the labels' observations, flat (one row per label), in the buffer's order
    :param actions: their actions
    :param start: the first label whose neighbours are searched
    :param radius: the largest root-mean-square difference per dimension of the standardised observations
    :param neighbours: the most pairs per new label
    :param moments: each dimension's mean and variance to standardise with (default: the observations')
    :return: the later and the earlier label of each pair (indices)
    """
    actions = np.asarray(actions).reshape(-1)
    none = np.zeros(0, dtype=np.int64)
    if start >= len(actions):
        return none, none
    observations = np.asarray(observations).reshape(len(actions), -1)
    if moments is None:
        moments = observations.mean(axis=0, dtype=np.float64), observations.var(axis=0, dtype=np.float64)
    mean, inverse_scale = moments[0], 1.0 / (np.sqrt(moments[1]) + 1e-8)
    limit = radius**2 * observations.shape[1]
    later: list[np.ndarray] = []
    earlier: list[np.ndarray] = []
    for action in np.unique(actions[start:]):
        same = np.flatnonzero(actions == action)
        new = same[same >= start]
        candidates = same[same < new[-1]]
        if not len(candidates):
            continue
        points = (observations[candidates] - mean) * inverse_scale
        norms = np.square(points).sum(axis=1)
        rows_per_block = max(1, SEARCH_BLOCK // len(candidates))
        for block in range(0, len(new), rows_per_block):
            rows = new[block : block + rows_per_block]
            queries = (observations[rows] - mean) * inverse_scale
            # |q - p|^2 = |q|^2 + |p|^2 - 2 q.p: the block's matrix, never a (rows x candidates x dimensions) array
            distances = np.square(queries).sum(axis=1)[:, None] + norms[None, :] - 2.0 * (queries @ points.T)
            distances[candidates[None, :] >= rows[:, None]] = np.inf  # only earlier labels
            keep = min(neighbours, len(candidates))
            nearest = np.argpartition(distances, keep - 1, axis=1)[:, :keep]
            close = np.take_along_axis(distances, nearest, axis=1) <= limit
            later.append(np.repeat(rows, keep)[close.reshape(-1)])
            earlier.append(candidates[nearest][close])
    if not later:
        return none, none
    return np.concatenate(later).astype(np.int64), np.concatenate(earlier).astype(np.int64)


def _padded(values: np.ndarray, length: int, fill: Any) -> np.ndarray:
    """``values`` made ``length`` long (at least) with ``fill`` at the end, in their own dtype."""
    if len(values) >= length:
        return values
    return np.concatenate([values, np.full(length - len(values), fill, dtype=values.dtype)])


class ConsistencyEstimator:
    """
    Online EM estimates of the consistency of each trainer (indexed as the feedback buffer's ``trainer_names``), from
    the pairs of labels of one action on nearly the same observation (see the module's docstring).

    :param prior: the consistency assumed before any label, in [0.5, 1)
    :param prior_strength: how many of a trainer's labels the prior weighs (> 0)
    :param radius: how close two observations must be for their labels to pair (the root-mean-square difference
        per dimension of the standardised observations, > 0)
    :param neighbours: the most earlier labels each new label pairs with (>= 1)
    :param min_labels: a trainer's labels in at least one pair before their estimate is used in the loss and judged
        (>= 1)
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
        #: The estimated rate of optimal actions among the paired labels
        self.optimal_rate = 0.5
        self._estimates = np.zeros(0)
        #: Whether each trainer's estimate has left its starting point (EM_START, for a first pair)
        self._started = np.zeros(0, dtype=bool)
        #: Whether each trainer has had ``min_labels`` paired labels (in some buffer): their estimate is then used
        self._trusted = np.zeros(0, dtype=bool)
        #: Where each trainer's prior is centred: ``prior``, then, after a ``reset``, the estimate from the last buffer
        self._centres = np.zeros(0)
        self.warned: set[int] = set()
        self.reset()

    def reset(self) -> None:
        """
        Forget the pairs (another feedback buffer), keeping the estimates as the new starting point: each trainer's
        estimate becomes the centre of their prior (worth ``prior_strength`` labels).
        """
        if len(self._estimates):
            self._centres = np.where(self._started, self._estimates, self._centres)
        #: The labels whose neighbours have been searched (the first ``n_searched`` of the buffer)
        self.n_searched = 0
        #: ``pair_counts[a, h, b, g]``: the pairs of a label ``h`` of trainer ``a`` and an earlier label ``g`` of ``b``
        self.pair_counts = np.zeros((0, 2, 0, 2), dtype=np.int64)
        #: Whether each searched label is in at least one pair, and how many of each trainer's are
        self.paired = np.zeros(0, dtype=bool)
        self._paired_counts = np.zeros(0, dtype=np.int64)
        self._moments = RunningMoments()
        self._grow(len(self._estimates))

    def __setstate__(self, state: dict[str, Any]) -> None:
        if "predictions" in state:  # saved by 0.x before the pairs: its estimates stay, the pairs are searched anew
            for name in ("predictions", "trained_on", "burn_in"):
                state.pop(name, None)
            counts = np.asarray(state.pop("_counts", np.zeros(0, dtype=np.int64)), dtype=np.int64)
            estimates = np.asarray(state["_estimates"], dtype=np.float64)
            state.update(radius=0.1, neighbours=5, optimal_rate=0.5, _started=counts > 0)
            state.update(_trusted=counts >= state["min_labels"], _centres=np.where(counts > 0, estimates, state["prior"]))
            self.__dict__.update(state)
            self.reset()
            return
        self.__dict__.update(state)

    def __len__(self) -> int:
        return self.n_searched

    @property
    def n_pairs(self) -> int:
        """How many pairs of labels the estimates come from."""
        return int(self.pair_counts.sum())

    def paired_labels(self) -> np.ndarray:
        """How many of each trainer's labels (of the current buffer) are in at least one pair."""
        return self._paired_counts.copy()

    def _grow(self, n_trainers: int) -> None:
        """Make room for ``n_trainers`` trainers (or more: every per-trainer array as long as the longest)."""
        n_trainers = max(n_trainers, len(self._estimates))
        self._estimates = _padded(self._estimates, n_trainers, self.prior)
        self._started = _padded(self._started, n_trainers, False)
        self._trusted = _padded(self._trusted, n_trainers, False)
        self._centres = _padded(self._centres, n_trainers, self.prior)
        self._paired_counts = _padded(self._paired_counts, n_trainers, 0)
        size = self.pair_counts.shape[0]
        if n_trainers > size:
            grown = np.zeros((n_trainers, 2, n_trainers, 2), dtype=np.int64)
            grown[:size, :, :size, :] = self.pair_counts
            self.pair_counts = grown

    def add_labels(self, observations: np.ndarray, actions: np.ndarray, labels: np.ndarray, trainers: np.ndarray) -> None:
        """
        Pair the labels that came after those already searched (in the buffer's order) with their neighbours.

        :param observations: every label's observation so far, flat (one row per label), in the buffer's order
        :param actions: every label's action so far
        :param labels: every label so far, 0 or 1
        :param trainers: every label's trainer so far (an index)
        """
        actions = np.asarray(actions).reshape(-1)
        start, n = self.n_searched, len(actions)
        if n <= start:
            return
        observations = np.asarray(observations).reshape(n, -1)
        labels = (np.asarray(labels).reshape(-1)[:n] > 0.5).astype(np.int64)
        trainers = np.asarray(trainers, dtype=np.int64).reshape(-1)[:n]
        self._grow(int(trainers.max()) + 1)
        self._moments.add(observations[start:n])
        later, earlier = neighbour_pairs(
            observations, actions, start, self.radius, self.neighbours, moments=self._moments.moments()
        )
        np.add.at(self.pair_counts, (trainers[later], labels[later], trainers[earlier], labels[earlier]), 1)
        paired = np.concatenate([self.paired, np.zeros(n - start, dtype=bool)])
        newly = np.zeros(n, dtype=bool)
        newly[later] = True
        newly[earlier] = True
        newly &= ~paired
        paired |= newly
        self.paired = paired
        self._paired_counts += np.bincount(trainers[newly], minlength=len(self._paired_counts))
        self._trusted |= self._paired_counts >= self.min_labels
        self.n_searched = n

    def estimates(self, n_trainers: int | None = None) -> np.ndarray:
        """The current estimate of each trainer's consistency (the prior for a trainer with no pair yet)."""
        if n_trainers is not None:
            self._grow(n_trainers)
        return self._estimates.copy()

    def pooled_estimate(self) -> float:
        """
        The estimate over every trainer's labels together (weighted by their numbers of paired labels in the current
        buffer; before any pair in it, the mean of the estimates that have left the prior, or the prior).
        """
        counts = self._paired_counts
        if counts.sum():
            return float((self._estimates * counts).sum() / counts.sum())
        return float(self._estimates[self._started].mean()) if self._started.any() else self.prior

    def loss_consistency(self, trainers: np.ndarray) -> np.ndarray:
        """
        The consistency of each label's trainer to use in the loss: the estimate, at least 0.5, once ``min_labels``
        of the trainer's labels have been paired (in this buffer or an earlier one); the prior before.
        """
        trainers = np.asarray(trainers, dtype=np.int64)
        estimates = self.estimates(int(trainers.max()) + 1 if len(trainers) else None)
        used = np.where(self._trusted, np.clip(estimates, 0.5, 1.0 - EPSILON), self.prior)
        return used[trainers]

    def update(self, iterations: int | None = None) -> None:
        """
        EM steps over every pair found so far, from the last estimates.

        :param iterations: EM steps, each from the estimates of the last; ``None``: until no estimate (nor the rate
            of optimal actions) moves by more than ``TOLERANCE`` (at most ``MAX_ITERATIONS``)
        """
        self._grow(len(self._estimates))
        counts = self.pair_counts.astype(np.float64)
        if not counts.sum():
            return
        # Each trainer's pair ends, and the prior's weight in pair ends (prior_strength of the trainer's paired labels)
        ends = counts.sum(axis=(1, 2, 3)) + counts.sum(axis=(0, 1, 3))
        active = ends > 0
        first = active & ~self._started
        self._estimates[first] = max(self.prior, EM_START)
        self._started |= active
        labels_paired = np.maximum(self._paired_counts, 1)
        pseudo = self.prior_strength * ends / labels_paired
        says_optimal = np.array([0.0, 1.0])
        for _ in range(MAX_ITERATIONS if iterations is None else iterations):
            last, last_rate = self._estimates, self.optimal_rate
            current = np.clip(self._estimates, EPSILON, 1.0 - EPSILON)
            rate = float(np.clip(self.optimal_rate, EPSILON, 1.0 - EPSILON))
            # The posterior of every (trainer, label, trainer, label) cell of the table
            posterior = pair_posterior(
                says_optimal[None, :, None, None],
                says_optimal[None, None, None, :],
                current[:, None, None, None],
                current[None, None, :, None],
                rate,
            )
            later_right = np.where(says_optimal[None, :, None, None] > 0.5, posterior, 1.0 - posterior)
            earlier_right = np.where(says_optimal[None, None, None, :] > 0.5, posterior, 1.0 - posterior)
            right = (counts * later_right).sum(axis=(1, 2, 3)) + (counts * earlier_right).sum(axis=(0, 1, 3))
            self._estimates = self._estimates.copy()
            self._estimates[active] = (right + pseudo * self._centres)[active] / (ends + pseudo)[active]
            self.optimal_rate = float((counts * posterior).sum() / counts.sum())
            if self.pooled_estimate() < 0.5:
                # Flipping every label's meaning fits the pairs as well: take the side where the trainers, all
                # together, are right more often than wrong
                self._estimates = np.where(active, 1.0 - self._estimates, self._estimates)
                self.optimal_rate = 1.0 - self.optimal_rate
            moved = max(np.abs(self._estimates - last).max(), abs(self.optimal_rate - last_rate))
            if iterations is None and moved <= TOLERANCE:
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
            if index not in self.warned and self._trusted[index] and estimates[index] < 0.5:
                self.warned.add(index)
                message = (
                    f"consistency='auto': the labels of trainer {name!r} agree with the other labels of the same states "
                    f"less often than chance (estimated C = {estimates[index]:.3f} < 0.5): an adversarial or confused "
                    "trainer; their labels are treated as uninformative (C = 0.5 in the loss)"
                )
                warnings.warn(message)
                messages.append(message)
        return messages
