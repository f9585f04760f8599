"""Aggregate statistics for benchmark results: pure functions, numpy in, numpy/float out.

Conventions (as in rliable, Agarwal et al. 2021, "Deep RL at the Edge of the Statistical Precipice"):

- a *score matrix* has shape ``[runs, tasks]``; one row per seed, one column per task/environment;
- a *curve array* has shape ``[seeds, evals]``; one row per seed, one column per evaluation point,
  with the matching ``steps`` of shape ``[evals]``.

Every function that draws random numbers takes an explicit ``rng: np.random.Generator``; nothing
here touches global random state. Inputs must be non-empty and NaN-free: both raise ``ValueError``
(no function silently skips NaN). Standard deviations over seeds use ``ddof=0`` throughout.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.integrate
import scipy.stats

Statistic = Callable[[np.ndarray], float]
"""Maps a score matrix ``[runs, tasks]`` to a scalar, e.g. :func:`iqm` or :func:`mean_score`."""


# ----------------------------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------------------------


def _as_array(x: np.ndarray, name: str, ndim: int | None = None) -> np.ndarray:
    """Float copy of ``x``; raises ValueError if empty, NaN-containing or of the wrong rank."""
    arr = np.asarray(x, dtype=float)
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} is empty (shape {arr.shape})")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN; remove or impute missing values first")
    return arr


def _check_interval_args(reps: int, confidence: float, rng: np.random.Generator) -> None:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if int(reps) != reps or reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")


def _stratified_resample(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap replicates of ``scores [runs, tasks]`` → ``[reps, runs, tasks]``.

    Runs are drawn with replacement independently within each task (stratified by task), so every
    replicate keeps the task mix of the original matrix.
    """
    runs, tasks = scores.shape
    rows = rng.integers(0, runs, size=(reps, runs, tasks))
    return scores[rows, np.arange(tasks)]


def _percentile_interval(replicates: np.ndarray, confidence: float) -> tuple[float, float]:
    """Percentile interval ``(lo, hi)`` of bootstrap replicates ``[reps]``."""
    alpha = 1.0 - confidence
    lo, hi = np.percentile(replicates, [100.0 * alpha / 2, 100.0 * (1.0 - alpha / 2)])
    return float(lo), float(hi)


# ----------------------------------------------------------------------------------------------
# point estimates over score matrices [runs, tasks]
# ----------------------------------------------------------------------------------------------


def iqm(x: np.ndarray) -> float:
    """Interquartile mean of all entries of ``x`` (any shape, usually ``[runs, tasks]``).

    The mean of the middle 50% of the pooled scores: ``scipy.stats.trim_mean(x.ravel(), 0.25)``,
    which cuts ``floor(0.25 * n)`` entries from each end (rliable's ``aggregate_iqm``).
    """
    arr = _as_array(x, "x")
    return float(scipy.stats.trim_mean(arr.ravel(), proportiontocut=0.25))


def mean_score(x: np.ndarray) -> float:
    """Mean of all entries of ``x`` (any shape, usually ``[runs, tasks]``)."""
    return float(_as_array(x, "x").mean())


def normalise(scores: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Per-task normalisation ``(scores - low) / (high - low)``.

    Args:
        scores: ``[..., tasks]``, usually ``[runs, tasks]``.
        low, high: ``[tasks]`` reference scores (e.g. random and expert) mapped to 0 and 1.

    Returns:
        Array of the same shape as ``scores``.

    Raises:
        ValueError: if ``high == low`` for any task, or the shapes do not match.
    """
    arr = _as_array(scores, "scores")
    low_t = _as_array(low, "low", ndim=1)
    high_t = _as_array(high, "high", ndim=1)
    if not (low_t.shape == high_t.shape == arr.shape[-1:]):
        raise ValueError(
            f"low {low_t.shape} and high {high_t.shape} must have shape [tasks] = {arr.shape[-1:]}"
        )
    span = high_t - low_t
    if np.any(span == 0):
        raise ValueError(f"high == low for task(s) {np.flatnonzero(span == 0).tolist()}")
    return (arr - low_t) / span


# ----------------------------------------------------------------------------------------------
# interval estimates
# ----------------------------------------------------------------------------------------------


def stratified_bootstrap_ci(
    scores: np.ndarray,
    statistic: Statistic,
    *,
    reps: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator,
) -> tuple[float, float, float]:
    """Point estimate and stratified-bootstrap percentile interval of ``statistic(scores)``.

    Each of ``reps`` replicates redraws the runs of every task with replacement, independently per
    task (Agarwal et al. 2021, Sec. 4; rliable ``StratifiedBootstrap``); the interval is the
    ``[(1 - confidence)/2, (1 + confidence)/2]`` percentile range of the replicate statistics.

    Args:
        scores: ``[runs, tasks]``.
        statistic: score matrix ``[runs, tasks]`` → float, e.g. :func:`iqm`.
        reps: number of bootstrap replicates.
        confidence: interval coverage in (0, 1).
        rng: the only source of randomness; the same seed gives the same interval.

    Returns:
        ``(point, lo, hi)`` with ``point = statistic(scores)``. With a single run per task there is
        nothing to resample and the degenerate interval ``(point, point, point)`` is returned.
    """
    arr = _as_array(scores, "scores", ndim=2)
    _check_interval_args(reps, confidence, rng)
    point = float(statistic(arr))
    if arr.shape[0] == 1:
        return point, point, point
    resampled = _stratified_resample(arr, reps, rng)  # [reps, runs, tasks]
    if statistic is mean_score:  # the same replicates, computed at once
        replicates = resampled.mean(axis=(1, 2))
    else:
        replicates = np.array([statistic(s) for s in resampled], dtype=float)
    lo, hi = _percentile_interval(replicates, confidence)
    return point, lo, hi


# ----------------------------------------------------------------------------------------------
# probability of improvement
# ----------------------------------------------------------------------------------------------


def _check_pair(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x_arr = _as_array(x, "x", ndim=2)
    y_arr = _as_array(y, "y", ndim=2)
    if x_arr.shape[1] != y_arr.shape[1]:
        raise ValueError(f"x and y must cover the same tasks, got shapes {x_arr.shape} and {y_arr.shape}")
    return x_arr, y_arr


def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + ½ P(X = Y) per replicate: ``x [..., nx, tasks]``, ``y [..., ny, tasks]`` → ``[...]``."""
    diff = x[..., :, None, :] - y[..., None, :, :]  # [..., nx, ny, tasks]
    per_task = (diff > 0).mean(axis=(-3, -2)) + 0.5 * (diff == 0).mean(axis=(-3, -2))  # [..., tasks]
    return per_task.mean(axis=-1)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """Average over tasks of P(X > Y), ties counting ½ (Agarwal et al. 2021, Sec. 4.3).

    Per task this is the Mann-Whitney U statistic of ``x`` against ``y`` divided by ``nx * ny``
    (equal to ``scipy.stats.mannwhitneyu(x[:, j], y[:, j]).statistic / (nx * ny)``), computed
    directly over all ``nx * ny`` pairs.

    Args:
        x: ``[runs_x, tasks]`` scores of algorithm X.
        y: ``[runs_y, tasks]`` scores of algorithm Y on the same tasks.

    Returns:
        A probability in [0, 1]; 0.5 when X and Y are indistinguishable.
    """
    x_arr, y_arr = _check_pair(x, y)
    return float(_poi(x_arr, y_arr))


def probability_of_improvement_ci(
    x: np.ndarray,
    y: np.ndarray,
    *,
    reps: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator,
) -> tuple[float, float, float]:
    """Probability of improvement with a stratified-bootstrap percentile interval.

    Each replicate resamples the runs of ``x`` and of ``y`` independently, and within each task
    (as rliable does for paired algorithms), then recomputes :func:`probability_of_improvement`.

    Args:
        x: ``[runs_x, tasks]``; y: ``[runs_y, tasks]``.
        reps, confidence, rng: as in :func:`stratified_bootstrap_ci`.

    Returns:
        ``(point, lo, hi)``; degenerate ``(point, point, point)`` when both have one run per task.
    """
    x_arr, y_arr = _check_pair(x, y)
    _check_interval_args(reps, confidence, rng)
    point = float(_poi(x_arr, y_arr))
    if x_arr.shape[0] == 1 and y_arr.shape[0] == 1:
        return point, point, point
    x_boot = _stratified_resample(x_arr, reps, rng)  # [reps, runs_x, tasks]
    y_boot = _stratified_resample(y_arr, reps, rng)  # [reps, runs_y, tasks]
    chunk = 256  # bounds the [chunk, runs_x, runs_y, tasks] pairwise array
    replicates = np.concatenate(
        [_poi(x_boot[i : i + chunk], y_boot[i : i + chunk]) for i in range(0, reps, chunk)]
    )
    lo, hi = _percentile_interval(replicates, confidence)
    return point, lo, hi


# ----------------------------------------------------------------------------------------------
# learning-curve statistics over curve arrays [seeds, evals]
# ----------------------------------------------------------------------------------------------


def max_of_mean(curves: np.ndarray) -> tuple[float, float, int]:
    """Maximum over evaluations of the seed-mean return, with the spread at that evaluation.

    The paper's Table I entry "maximum average return over trials ± std".

    Args:
        curves: ``[seeds, evals]``.

    Returns:
        ``(max_mean, std, argmax)``: ``max_mean = max_e mean_s curves[s, e]``; ``std`` is the
        population std (``ddof=0``) over seeds at ``argmax``, the first evaluation index attaining
        the maximum.
    """
    arr = _as_array(curves, "curves", ndim=2)
    mean_e = arr.mean(axis=0)
    best = int(np.argmax(mean_e))
    return float(mean_e[best]), float(arr[:, best].std(ddof=0)), best


def final_mean(curves: np.ndarray, last_k: int) -> np.ndarray:
    """Per-seed mean of the last ``last_k`` evaluations.

    Args:
        curves: ``[seeds, evals]``.
        last_k: number of trailing evaluations, ``1 <= last_k <= evals``.

    Returns:
        ``[seeds]``.
    """
    arr = _as_array(curves, "curves", ndim=2)
    if int(last_k) != last_k or not 1 <= last_k <= arr.shape[1]:
        raise ValueError(f"last_k must be an integer in [1, {arr.shape[1]}], got {last_k}")
    return arr[:, -int(last_k) :].mean(axis=1)


def auc(curves: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Per-seed normalised area under the learning curve.

    ``trapezoid(curves[s], steps) / (steps[-1] - steps[0])``: the time-average return over the
    evaluated span, in the units of the return. With a single evaluation the value itself.

    Args:
        curves: ``[seeds, evals]``.
        steps: ``[evals]`` environment steps of the evaluations, strictly increasing.

    Returns:
        ``[seeds]``.
    """
    arr = _as_array(curves, "curves", ndim=2)
    steps_e = _as_array(steps, "steps", ndim=1)
    if steps_e.shape[0] != arr.shape[1]:
        raise ValueError(f"steps has {steps_e.shape[0]} entries but curves has {arr.shape[1]} evals")
    if arr.shape[1] == 1:
        return arr[:, 0].copy()
    if np.any(np.diff(steps_e) <= 0):
        raise ValueError("steps must be strictly increasing")
    area = scipy.integrate.trapezoid(arr, steps_e, axis=1)
    return area / (steps_e[-1] - steps_e[0])


def mean_and_half_std_band(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seed-mean learning curve with a ± ½·std band (the paper's learning-curve plots).

    Args:
        curves: ``[seeds, evals]``.

    Returns:
        ``(mean, lower, upper)``, each ``[evals]``: ``mean ∓ 0.5 * std`` with ``ddof=0`` over seeds.
    """
    arr = _as_array(curves, "curves", ndim=2)
    mean_e = arr.mean(axis=0)
    half_std_e = 0.5 * arr.std(axis=0, ddof=0)
    return mean_e, mean_e - half_std_e, mean_e + half_std_e


def mean_ci_band(
    curves: np.ndarray,
    *,
    reps: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seed-mean learning curve with a bootstrap percentile CI of the mean at each evaluation.

    Each of ``reps`` replicates redraws the seeds (rows) with replacement, the same draw for every
    evaluation (a seed's curve stays whole), and takes the mean per evaluation.

    Args:
        curves: ``[seeds, evals]``.
        reps, confidence, rng: as in :func:`stratified_bootstrap_ci`.

    Returns:
        ``(mean, lo, hi)``, each ``[evals]``; with one seed ``lo = hi = mean`` (nothing to resample).
    """
    arr = _as_array(curves, "curves", ndim=2)
    _check_interval_args(reps, confidence, rng)
    mean_e = arr.mean(axis=0)
    if arr.shape[0] == 1:
        return mean_e, mean_e.copy(), mean_e.copy()
    rows = rng.integers(0, arr.shape[0], size=(reps, arr.shape[0]))  # [reps, seeds]
    replicates = arr[rows].mean(axis=1)  # [reps, evals]
    alpha = 1.0 - confidence
    lo, hi = np.percentile(replicates, [100.0 * alpha / 2, 100.0 * (1.0 - alpha / 2)], axis=0)
    return mean_e, lo, hi
