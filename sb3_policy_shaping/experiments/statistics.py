"""Section 4's statistics: a one-way ANOVA over the algorithms and Tukey HSD pairwise p-values (scipy)."""

import itertools
from typing import Any

import numpy as np
from scipy import stats


def anova_and_tukey(groups: dict[str, np.ndarray]) -> dict[str, Any]:
    """
    :param groups: the AUCs of each algorithm (at least two groups, each with at least two values)
    :return: ``{"anova_p": p, "anova_f": F, "tukey": {(a, b): p, ...}}`` for every pair of groups, in order
    """
    names = list(groups)
    samples = [np.asarray(groups[name], dtype=np.float64) for name in names]
    if len(samples) < 2 or any(len(sample) < 2 for sample in samples):
        raise ValueError("anova_and_tukey needs at least two groups of at least two values each")
    anova = stats.f_oneway(*samples)
    tukey = stats.tukey_hsd(*samples)
    pairs = {(names[i], names[j]): float(tukey.pvalue[i, j]) for i, j in itertools.combinations(range(len(names)), 2)}
    return {"anova_f": float(anova.statistic), "anova_p": float(anova.pvalue), "tukey": pairs}


def one_sided_welch(a: np.ndarray, b: np.ndarray) -> float:
    """
    The one-sided Welch t-test's p-value for "``a``'s mean is greater than ``b``'s"; NaN with fewer than two values
    in ``a``; with no spread in either sample, 0 if ``a``'s value is greater, else 1 (the t statistic is undefined).
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if len(a) < 2:
        return float("nan")
    if np.allclose(a, a[0]) and np.allclose(b, b[0]):
        return 0.0 if a[0] > b[0] else 1.0
    return float(stats.ttest_ind(a, b, equal_var=False, alternative="greater").pvalue)


def format_p(p: float) -> str:
    """p-values as the paper's Table 1 writes them."""
    if np.isnan(p):
        return "n/a"
    for bound in (0.001, 0.005, 0.01):
        if p < bound:
            return f"p < {bound:g}"
    return f"p = {p:.6f}".rstrip("0").rstrip(".")
