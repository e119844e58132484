"""Statistics (scipy) of the study and of the measurements the evaluation layer makes: architecture comparisons,
bootstrap intervals and learning-curve markers."""

from __future__ import annotations

import numpy as np
from scipy import stats


def cohens_d(a: np.ndarray, b: np.ndarray) -> float:
    """Standardised mean difference with the pooled standard deviation."""
    na, nb = len(a), len(b)
    if na < 2 or nb < 2:
        return float("nan")
    pooled = np.sqrt(((na - 1) * np.var(a, ddof=1) + (nb - 1) * np.var(b, ddof=1)) / (na + nb - 2))
    return float((np.mean(a) - np.mean(b)) / pooled) if pooled > 0 else float("nan")


def mean_interval(values: np.ndarray, confidence: float = 0.95) -> tuple[float, float, float]:
    """Mean and its t-interval over controllers."""
    mean = float(np.mean(values))
    if len(values) < 2 or np.std(values) == 0:
        return mean, mean, mean
    low, high = stats.t.interval(confidence, len(values) - 1, loc=mean, scale=stats.sem(values))
    return mean, float(low), float(high)


def welch_p(a: np.ndarray, b: np.ndarray) -> float:
    """Two-tailed Welch p of two sets of scores; NaN where either has fewer than two or does not vary (a t-test
    means nothing there)."""
    if len(a) > 1 and len(b) > 1 and np.std(a) > 0 and np.std(b) > 0:
        return float(stats.ttest_ind(a, b, equal_var=False).pvalue)
    return float("nan")


def compare_architectures(decentralized: np.ndarray, centralized: np.ndarray, top: int = 10) -> dict:
    """Mean ± std, two-tailed Welch t-test, Cohen's d and the rank-sum test on each side's ``top`` best."""
    d, c = np.asarray(decentralized, float), np.asarray(centralized, float)
    result = {
        "n_decentralized": len(d),
        "n_centralized": len(c),
        "decentralized_mean": float(np.mean(d)) if len(d) else float("nan"),
        "decentralized_std": float(np.std(d, ddof=1)) if len(d) > 1 else float("nan"),
        "centralized_mean": float(np.mean(c)) if len(c) else float("nan"),
        "centralized_std": float(np.std(c, ddof=1)) if len(c) > 1 else float("nan"),
        "welch_p": float("nan"),
        "cohens_d": cohens_d(d, c),
        "top10_ranksum_p": float("nan"),
    }
    if len(d) > 1 and len(c) > 1:
        result["welch_p"] = float(stats.ttest_ind(d, c, equal_var=False).pvalue)
        k = min(top, len(d), len(c))
        result["top10_ranksum_p"] = float(
            stats.mannwhitneyu(np.sort(d)[-k:], np.sort(c)[-k:], alternative="two-sided").pvalue
        )
    return result


def mean_curve(runs: list[list[dict]], column: str = "mean_return") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over runs of ``column`` against env steps, on the env steps any run has a row for up to the
    shortest run's last (runs cut to the shortest). Each run's value at a step is its latest value at or before it:
    an iteration in which no episode ended has no return and keeps the one before, so a progress file keeping only
    some rows (as ``export_study`` writes them) gives the same curve at the steps it kept; 0 before a run's first."""
    end = min(float(r[-1]["env_steps"]) for r in runs)
    steps = np.unique([float(row["env_steps"]) for r in runs for row in r if float(row["env_steps"]) <= end])
    values = np.empty((len(runs), len(steps)))
    for v, run in zip(values, runs):
        known = [row for row in run if row[column] not in ("", None)]
        at = np.array([float(row["env_steps"]) for row in known])
        latest = np.searchsorted(at, steps, side="right") - 1  # each step's last known row; -1 before the first
        v[:] = np.array([float(row[column]) for row in known] + [0.0])[latest]
    return steps, values.mean(0), values.std(0)


def learning_curve_marker(
    decentralized, centralized, final_fraction: float = 0.05, budget: float | None = None
) -> dict:
    """Where the decentralized mean curve first reaches the centralized final mean (the mean of the last
    ``final_fraction`` of the centralized curve), as env steps and as a fraction of training: of ``budget`` [env
    steps per controller] if given, else of the curve's last step. ``curve_end`` is that last step, which is short of
    the budget where progress rows are missing; ``budget`` is kept beside it."""
    steps_d, mean_d, _ = decentralized
    _, mean_c, _ = centralized
    tail = max(1, int(len(mean_c) * final_fraction))
    final = float(np.mean(mean_c[-tail:]))
    end = float(steps_d[-1])
    reached = np.nonzero(mean_d >= final)[0]
    if len(reached) == 0:
        return {"centralized_final": final, "env_steps": None, "fraction": None, "curve_end": end, "budget": budget}
    step = float(steps_d[reached[0]])
    fraction = step / (budget or end)
    return {"centralized_final": final, "env_steps": step, "fraction": fraction, "curve_end": end, "budget": budget}


def bootstrap_interval(groups, statistic, confidence: float, resamples: int, seed: int):
    """The percentile bootstrap interval of ``statistic`` (vectorised, one argument per group), each group resampled
    on its own (scipy.stats.bootstrap)."""
    return stats.bootstrap(
        tuple(groups),
        statistic,
        paired=False,
        vectorized=True,
        confidence_level=confidence,
        n_resamples=resamples,
        method="percentile",
        random_state=np.random.default_rng(seed),
    ).confidence_interval


def difference_of_means(
    decentralized: np.ndarray, centralized: np.ndarray, confidence: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> dict:
    """Decentralized minus centralized mean score, its bootstrap interval (each group resampled on its own,
    percentile method, scipy.stats.bootstrap) and the two-tailed Welch p."""
    d, c = np.asarray(decentralized, float), np.asarray(centralized, float)
    out = {
        "n_decentralized": len(d),
        "n_centralized": len(c),
        "difference": float(np.mean(d) - np.mean(c)),
        "low": float("nan"),
        "high": float("nan"),
        "welch_p": float("nan"),
        "confidence": confidence,
    }
    if len(d) > 1 and len(c) > 1:
        interval = bootstrap_interval(
            (d, c), lambda x, y, axis: np.mean(x, axis=axis) - np.mean(y, axis=axis), confidence, resamples, seed
        )
        out.update(
            low=float(interval.low),
            high=float(interval.high),
            welch_p=float(stats.ttest_ind(d, c, equal_var=False).pvalue),
        )
    return out


def shift_of_difference(
    decentralized: np.ndarray,
    centralized: np.ndarray,
    reference_decentralized: np.ndarray,
    reference_centralized: np.ndarray,
    confidence: float = 0.95,
    resamples: int = 10_000,
    seed: int = 0,
) -> dict:
    """How far a variant moves the decentralized-minus-centralized difference from a reference study's: (variant's
    difference) - (reference's), with a bootstrap interval (the four groups of controllers resampled each on its
    own, percentile method) and the two-tailed p of a normal approximation with the groups' Welch standard errors."""
    groups = [
        np.asarray(g, float) for g in (decentralized, centralized, reference_decentralized, reference_centralized)
    ]
    d, c, rd, rc = groups
    out = {
        "shift": float((d.mean() - c.mean()) - (rd.mean() - rc.mean())),
        "shift_low": float("nan"),
        "shift_high": float("nan"),
        "shift_p": float("nan"),
    }
    if all(len(g) > 1 for g in groups):

        def statistic(a, b, x, y, axis):
            return (np.mean(a, axis=axis) - np.mean(b, axis=axis)) - (np.mean(x, axis=axis) - np.mean(y, axis=axis))

        interval = bootstrap_interval(groups, statistic, confidence, resamples, seed)
        se = float(np.sqrt(sum(g.var(ddof=1) / len(g) for g in groups)))
        p = float(2 * stats.norm.sf(abs(out["shift"]) / se)) if se > 0 else float("nan")
        out.update(shift_low=float(interval.low), shift_high=float(interval.high), shift_p=p)
    return out
