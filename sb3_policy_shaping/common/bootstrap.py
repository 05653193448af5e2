"""
Each head of the feedback ensemble trains on its own view of the labels (an online bootstrap, as in Bootstrapped
DQN): label ``i`` is in head ``k``'s view with probability ``p``, decided once for all by a hash of ``(seed, i, k)``,
so that a head never sees a label it left out, across trainings, saves and loads, at no cost per gradient step
beyond a weighted mean. Heads then disagree where they were told different things, or nothing.
"""

import numpy as np

#: ``feedback_bootstrap`` by default with ``feedback_query="uncertainty"`` (each label in half the heads' views)
UNCERTAINTY_BOOTSTRAP = 0.5

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)


def _splitmix64(values: np.ndarray) -> np.ndarray:
    """A 64-bit integer hash (SplitMix64's finaliser), elementwise, wrapping as unsigned integers do."""
    z = values + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _MIX_1
    z = (z ^ (z >> np.uint64(27))) * _MIX_2
    return z ^ (z >> np.uint64(31))


def bootstrap_weights(indices: np.ndarray, n_heads: int, probability: float, seed: int) -> np.ndarray:
    """
    The weight of each label for each head: ``1 / probability`` where the label is in the head's view, else 0
    (so that a head's loss keeps the scale of a plain mean). With one head, or ``probability = 1``, every weight is 1.

    :param indices: the labels' indices in the feedback buffer, shape (batch,)
    :param n_heads: number of heads (>= 1)
    :param probability: probability that a label is in a head's view, in (0, 1]
    :param seed: the run's seed of the views
    :return: float32 array, shape (batch, n_heads)
    """
    indices = np.asarray(indices, dtype=np.int64).reshape(-1)
    if n_heads == 1 or probability >= 1.0:
        return np.ones((len(indices), n_heads), dtype=np.float32)
    keys = (indices.astype(np.uint64)[:, None] * np.uint64(n_heads)) + np.arange(n_heads, dtype=np.uint64)[None, :]
    mixed = _splitmix64(keys ^ _splitmix64(np.asarray([seed], dtype=np.uint64)))
    uniform = (mixed >> np.uint64(11)).astype(np.float64) * 2.0**-53
    return np.where(uniform < probability, np.float32(1.0 / probability), np.float32(0.0))
