"""Generic, seeded RANSAC over a model protocol (vectorised over hypotheses).

The design follows scikit-image's ``measure.ransac``: any model that can *estimate* parameters from
a minimal sample and give *residuals* of data under those parameters can be fitted; the random
generator is passed in explicitly; a failed fit is a result that carries its reason rather than an
exception. Unlike scikit-image, hypotheses are estimated and scored in batches (one matrix product
for many hypotheses), which is what makes a few hundred hypotheses affordable in a few milliseconds.

Scoring is MSAC (Torr & Zisserman, CVIU 2000): the cost of a hypothesis is
``sum_i w_i min(r_i^2, t_i^2)``, where ``t_i`` is the inlier threshold of datum ``i``.
The number of hypotheses adapts to the best inlier ratio found so far (Fischler & Bolles, 1981):
``n = log(1 - confidence) / log(1 - ratio^m)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


class BatchModel(Protocol):
    """What :func:`ransac` needs from a model.

    Attributes
    ----------
    min_samples : int
        Size of a minimal sample.
    """

    min_samples: int

    def estimate_batch(self, data: Any, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Parameters of ``B`` hypotheses from ``samples: (B, min_samples) int`` indices into ``data``.

        Returns ``(params (B, ...), ok (B,) bool)``; ``ok`` is False for a degenerate sample.
        """
        ...

    def residuals_batch(self, params: np.ndarray, data: Any) -> np.ndarray:
        """Residuals ``(B, N)`` float64 of every datum under each of ``B`` hypotheses."""
        ...

    # Optional: ``squared_residuals_batch(params, data) -> (B, N)`` float32 or float64, the squared
    # residuals, all finite; used for scoring in place of ``residuals_batch`` where a model has it.


@dataclass(frozen=True)
class RansacResult:
    """The outcome of :func:`ransac`.

    Attributes
    ----------
    success : bool
        True when a hypothesis with at least ``min_inliers`` inliers was found.
    params : array or None
        The best hypothesis' parameters (None on failure).
    inliers : (N,) bool
        Inlier mask of the best hypothesis (all False on failure).
    cost : float
        Its MSAC cost (``inf`` on failure).
    n_hypotheses : int
        Number of hypotheses drawn.
    reason : str or None
        Why the fit failed (None on success).
    """

    success: bool
    params: np.ndarray | None
    inliers: np.ndarray
    cost: float
    n_hypotheses: int
    reason: str | None = None


def draw_samples(rng: np.random.Generator, n: int, m: int, count: int, p: np.ndarray | None = None) -> np.ndarray:
    """``count`` samples of ``m`` distinct indices out of ``n``, ``(count, m)`` int64.

    ``p`` (N,) are optional sampling probabilities (e.g. favouring long segments). Rows with a repeated
    index are redrawn up to three times (vectorised); a row that still repeats one is left for the
    model's degeneracy test to reject. Indices are drawn by inverting the cumulative distribution of
    ``p`` at uniform variates (what ``Generator.choice`` does, without its per-call checks).
    """
    cdf = None if p is None else np.cumsum(p / np.sum(p))

    def draw(rows: int) -> np.ndarray:
        if cdf is None:
            return rng.integers(0, n, size=(rows, m))
        return np.minimum(np.searchsorted(cdf, rng.random((rows, m)), side="right"), n - 1)

    idx = draw(count)
    if m > 1:
        for _ in range(3):
            dup = np.zeros(len(idx), dtype=bool)
            for a in range(m - 1):
                for b in range(a + 1, m):  # column pairs: cheaper than np.any over (count, m) blocks
                    dup |= idx[:, a] == idx[:, b]
            if not dup.any():
                break
            idx[dup] = draw(int(dup.sum()))
    return idx


def ransac(
    model: BatchModel,
    data: Any,
    n_data: int,
    threshold: float | np.ndarray,
    rng: np.random.Generator | int,
    max_hypotheses: int = 1000,
    min_hypotheses: int = 64,
    batch_size: int = 128,
    confidence: float = 0.999,
    weights: np.ndarray | None = None,
    sample_p: np.ndarray | None = None,
    min_inliers: int | None = None,
    preview: tuple[Any, np.ndarray] | None = None,
    preview_keep: float = 0.125,
) -> RansacResult:
    """Fit ``model`` to ``data`` robustly.

    Parameters
    ----------
    model : BatchModel
    data : anything ``model`` understands, holding ``n_data`` data.
    threshold : float or (N,) float64
        Inlier threshold(s) on the residuals, in the residuals' unit.
    rng : numpy Generator, or an int seed; the only source of randomness (same seed, same result).
    max_hypotheses, min_hypotheses : bounds on the number of hypotheses drawn.
    batch_size : hypotheses estimated and scored together.
    confidence : probability of drawing at least one all-inlier sample, for the adaptive stop.
    weights : (N,) float64, optional
        Weight of each datum in the MSAC cost and in the inlier count used for the stop (default 1).
    sample_p : (N,) float64, optional
        Sampling probabilities (normalised here).
    min_inliers : int, optional
        Fewer inliers than this is a failure (default ``min_samples + 1``).
    preview : (data_subset, index), optional
        Preemptive scoring (Nister, ICCV 2003): every hypothesis of a batch is first scored on
        ``data_subset`` (the data at ``index``, an int array into ``data``, in the form the model reads),
        and only the best ``preview_keep`` fraction of the batch is scored on all data. This makes many more
        hypotheses affordable; the winner is still the lowest full MSAC cost among those scored.
    preview_keep : float
        Fraction of each batch kept after the preview (at least one hypothesis).
    """
    rng = np.random.default_rng(rng)  # a Generator comes back as it is
    m = int(model.min_samples)
    min_inliers = m + 1 if min_inliers is None else int(min_inliers)
    empty = np.zeros(n_data, dtype=bool)
    if n_data < max(m, min_inliers):
        return RansacResult(False, None, empty, math.inf, 0, f"too few data ({n_data} < {max(m, min_inliers)})")
    w = np.ones(n_data) if weights is None else np.asarray(weights, dtype=np.float64)
    t2 = np.asarray(threshold, dtype=np.float64) ** 2
    p = None
    if sample_p is not None:
        p = np.asarray(sample_p, dtype=np.float64)
        p = p / p.sum()

    t2f = np.asarray(t2, dtype=np.float32)
    wf = w.astype(np.float32)
    sq = getattr(model, "squared_residuals_batch", None)

    def squared(params: np.ndarray, d: Any) -> np.ndarray:
        # A model may give squared residuals directly (cheaper: no square root, lower precision; finite).
        if sq is not None:
            return sq(params, d)
        r2 = model.residuals_batch(params, d) ** 2  # (B, N)
        return np.where(np.isfinite(r2), r2, np.inf)

    def msac(r2: np.ndarray, thr2: np.ndarray, thr2f: np.ndarray, wt: np.ndarray, wtf: np.ndarray) -> np.ndarray:
        """MSAC costs ``(B,)`` of squared residuals ``(B, N)``, in the residuals' precision."""
        if r2.dtype == np.float64:
            return np.minimum(r2, thr2) @ wt
        return (np.minimum(r2, thr2f) @ wtf).astype(np.float64)

    if preview is not None:
        preview_data, preview_index = preview[0], np.asarray(preview[1], dtype=np.intp)
        pt2 = t2[preview_index] if t2.ndim else t2
        pt2f, pw = np.asarray(pt2, dtype=np.float32), w[preview_index]
        pwf = pw.astype(np.float32)
    best_cost, best_params, best_inliers = math.inf, None, empty
    needed, drawn = max_hypotheses, 0
    w_total = float(w.sum())
    while drawn < min(needed, max_hypotheses):
        count = min(batch_size, max_hypotheses - drawn)
        samples = draw_samples(rng, n_data, m, count, p)
        drawn += count
        params, ok = model.estimate_batch(data, samples)
        if not np.any(ok):
            continue
        params = params[ok]
        if preview is not None and len(params) > 1:
            keep = max(int(math.ceil(preview_keep * len(params))), 1)
            pre = msac(squared(params, preview_data), pt2, pt2f, pw, pwf)
            params = params[np.sort(np.argsort(pre, kind="stable")[:keep])]
        r2 = squared(params, data)
        costs = msac(r2, t2, t2f, w, wf)
        k = int(np.argmin(costs))
        if costs[k] < best_cost:
            best_cost, best_params = float(costs[k]), params[k]
            best_inliers = r2[k] < t2
            ratio = float(w[best_inliers].sum()) / w_total if w_total > 0 else 0.0
            if 0.0 < ratio < 1.0:
                denom = math.log(max(1.0 - ratio**m, 1e-12))
                needed = max(min_hypotheses, int(math.ceil(math.log(1.0 - confidence) / denom)))
            elif ratio >= 1.0:
                needed = min_hypotheses
    if best_params is None:
        return RansacResult(False, None, empty, math.inf, drawn, "no non-degenerate sample")
    if int(best_inliers.sum()) < min_inliers:
        return RansacResult(
            False, None, empty, math.inf, drawn, f"no consensus ({int(best_inliers.sum())} < {min_inliers} inliers)"
        )
    return RansacResult(True, best_params, best_inliers, best_cost, drawn)
