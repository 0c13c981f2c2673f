"""Vanishing points of a Manhattan-like scene: lateral, vertical and forward directions through ``K``.

Every segment ``s`` is lifted to its *interpretation plane*: the plane through the optical centre and
the segment, with unit normal ``n = K^T l / |K^T l|`` (``l`` the segment's image line). A direction
``d`` (unit, cam frame) is the vanishing direction of the segment when ``n . d = 0``. The residual of
a segment under a direction is the sine of the angle, seen at the segment's midpoint ray ``m``,
between the segment's great circle and the great circle through ``m`` and ``d``:
``r = |n . d| / |m x d|`` (the image angle between the segment and the line joining its midpoint to
the vanishing point, in the calibrated camera). This is the right spherical triangle's ``sin A = sin a / sin c``
(one of Napier's rules; e.g. Todhunter, *Spherical Trigonometry*): ``A`` the angle at ``m``, ``a`` the arc
from ``d`` to the segment's great circle (``sin a = |n . d|``), ``c`` the arc from ``m`` to ``d``.

Three mutually orthogonal directions (orthogonality enforced through ``K``) are fitted by seeded
RANSAC (:mod:`geomono.ransac`) over 3-segment samples: two segments give ``d1 = n_a x n_b``, a third
gives ``d2 = d1 x n_c`` and ``d3 = d1 x d2`` (the minimal Manhattan solver, cf. Bazin et al., IROS
2012, and Lu et al., WACV 2017, who use the same construction with an exhaustive search over ``d2``).
The winner is refined by robust Gauss-Newton over *all* inlier segments of the supported directions,
on the rotation itself (so orthogonality holds exactly; the right perturbation ``R exp([dw]x)``, e.g.
Sola, Deray & Atchuthan, "A micro Lie theory for state estimation in robotics", 2018), with Huber weights
by iteratively reweighted least squares (Huber 1964; Holland & Welsch 1977); its covariance comes from the
same normal equations, ``cov = sigma^2 H^-1`` with ``sigma^2`` the weighted residual variance (backward
propagation of covariance, Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., sec. 5.2). Where the refined frame
has a supported forward direction but no supported vertical one, the vertical orthogonal to the forward one
can be searched among the other segments (``complete_vertical``, :func:`search_vertical`).

Columns of the returned rotation are ordered like the ``level`` frame: lateral (x, right), vertical
(y, down: the road normal) and forward (z, along the road), so that
``R_cam_manhattan = R_cam_level @ Ry(yaw)`` (``CONVENTIONS.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from geomono.ransac import ransac
from geomono.segments import segment_lengths, segment_lines

AXES = ("lateral", "vertical", "forward")
_EPS = 1e-12


@dataclass(frozen=True)
class SegmentRays:
    """Segments lifted to the calibrated camera.

    Attributes
    ----------
    normals : (N, 3) float64
        Unit normals of the interpretation planes, cam frame.
    mids : (N, 3) float64
        Unit rays through the segments' midpoints, cam frame.
    lengths_px : (N,) float64
        Segment lengths, px.
    """

    normals: np.ndarray
    mids: np.ndarray
    lengths_px: np.ndarray

    def __len__(self) -> int:
        return len(self.lengths_px)

    def nm32(self) -> np.ndarray:
        """``[normals; mids]^T`` as one ``(3, 2N)`` float32 array (cached), for batch scoring."""
        cached = self.__dict__.get("_nm32")
        if cached is None:
            cached = np.ascontiguousarray(np.concatenate([self.normals, self.mids], axis=0).T.astype(np.float32))
            object.__setattr__(self, "_nm32", cached)
        return cached

    def normals_t(self) -> np.ndarray:
        """The normals as one ``(3, N)`` float64 array (cached), for the minimal solver."""
        cached = self.__dict__.get("_normals_t")
        if cached is None:
            cached = np.ascontiguousarray(self.normals.T)
            object.__setattr__(self, "_normals_t", cached)
        return cached

    def subset(self, mask: np.ndarray) -> SegmentRays:
        """The rays of the selected segments."""
        return SegmentRays(self.normals[mask], self.mids[mask], self.lengths_px[mask])


def lift_segments(segments: np.ndarray, K: np.ndarray) -> SegmentRays:
    """Interpretation-plane normals and midpoint rays of segments.

    Parameters
    ----------
    segments : (N, 4) float64, ``(u0, v0, u1, v1)`` px, finite and of non-zero length.
    K : (3, 3) float64 camera matrix.

    Raises
    ------
    ValueError
        For a non-finite or zero-length segment: it has no line, and would poison every fit (a NaN length
        makes every weight NaN; a zero normal is an inlier of every direction).
    """
    segs = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    K = np.asarray(K, dtype=np.float64)
    lengths = segment_lengths(segs)
    bad = ~(np.isfinite(lengths) & (lengths > 0))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"lift_segments: {int(bad.sum())} segments are non-finite or of zero length (the first, row {i}: "
            f"{segs[i].tolist()}); drop them first"
        )
    lines = segment_lines(segs)
    normals = lines @ K  # (K^T l)^T = l^T K
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), _EPS)
    mid_px = np.stack([(segs[:, 0] + segs[:, 2]) / 2, (segs[:, 1] + segs[:, 3]) / 2, np.ones(len(segs))], axis=1)
    mids = mid_px @ np.linalg.inv(K).T
    mids /= np.linalg.norm(mids, axis=1, keepdims=True)
    return SegmentRays(normals, mids, lengths)


def direction_residuals(d: np.ndarray, rays: SegmentRays) -> np.ndarray:
    """Residuals ``|n . d| / |m x d|`` of every segment under directions ``d``.

    Parameters
    ----------
    d : (..., 3) float64 unit directions, cam frame.

    Returns
    -------
    (..., N) float64, the sine of the image angle (``inf`` when ``d`` lies on the midpoint ray).

    Notes
    -----
    ``sin A = sin a / sin c`` in the right spherical triangle (Napier's rules) with ``sin a = |n . d|`` and
    ``sin c = |m x d|``; see the module docstring.
    """
    nd = np.abs(d @ rays.normals.T)
    md = d @ rays.mids.T
    sin_phi = np.sqrt(np.maximum(1.0 - md * md, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = nd / sin_phi
    return np.where(sin_phi > 1e-6, r, np.inf)


class ManhattanModel:
    """The 3-segment minimal solver for three orthogonal directions (a :class:`geomono.ransac.BatchModel`).

    Parameters are ``(3, 3)`` rotations whose columns are the three directions (in no particular order);
    the residual of a segment is its smallest residual over the three directions.
    """

    min_samples = 3

    def estimate_batch(self, data: SegmentRays, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rotations ``(B, 3, 3)`` from samples ``(B, 3)`` and a validity mask ``(B,)``.

        Computed component-first, ``(3, B)`` rows, so that every step is arithmetic on contiguous rows.
        """
        nt = data.normals_t()
        a, b, c = (nt[:, samples[:, k]] for k in range(3))
        d1 = _cross_rows(a, b)
        d2 = _cross_rows(d1, c)
        n1 = np.sqrt(d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2])
        n2 = np.sqrt(d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2])
        # Near-parallel planes (sin < 1e-3) give an ill-defined intersection.
        ok = (n1 > 1e-3) & (n2 > 1e-3 * np.maximum(n1, _EPS))
        d1 = d1 / np.maximum(n1, _EPS)
        d2 = d2 / np.maximum(n2, _EPS)
        d3 = _cross_rows(d1, d2)
        return np.stack([d1, d2, d3]).transpose(2, 1, 0), ok  # (direction, component, B) -> (B, component, direction)

    def residuals_batch(self, params: np.ndarray, data: SegmentRays) -> np.ndarray:
        """Smallest residual over the three directions, ``(B, N)``."""
        d = np.swapaxes(params, 1, 2)  # (B, 3 directions, 3)
        return direction_residuals(d, data).min(axis=1)

    def squared_residuals_batch(self, params: np.ndarray, data: SegmentRays) -> np.ndarray:
        """Smallest squared residual over the three directions, ``(B, N)`` float32 (for scoring), all finite.

        ``r^2 = (n . d)^2 / max(1 - (m . d)^2, 1e-6)`` in single precision, one matrix product for
        all ``3 B`` directions and both the normals and the midpoint rays, in place. The floor
        (``sin phi >= 1e-3``, 0.06 degrees from a segment's midpoint ray) caps what
        :func:`direction_residuals` computes there; that one is ``inf`` only within 6e-5 degrees
        (``sin phi <= 1e-6``), so between the two the residuals differ.
        """
        B = len(params)
        N = len(data)
        d = np.swapaxes(params, 1, 2).reshape(3 * B, 3).astype(np.float32)
        prod = d @ data.nm32()  # (3B, 2N): n . d, then m . d
        np.square(prod, out=prod)  # the whole array at once: elementwise on a strided half is much slower
        den = np.subtract(np.float32(1.0), prod[:, N:])  # contiguous (3B, N)
        np.copyto(den, np.float32(1e-6), where=den < 1e-6)  # np.maximum with a scalar is 3x slower here
        r2 = np.divide(prod[:, :N], den, out=den).reshape(B, 3, N)
        return np.minimum(np.minimum(r2[:, 0], r2[:, 1]), r2[:, 2])


@dataclass(frozen=True)
class VanishingResult:
    """Three orthogonal vanishing directions with their support.

    Attributes
    ----------
    success : bool
    reason : str or None
        Why no directions were found (None on success).
    R_cam_manhattan : (3, 3) float64 or None
        Columns: lateral (right), vertical (down), forward (z > 0) directions in the cam frame; a
        proper rotation, ``R_cam_level @ Ry(yaw)``.
    supported : (3,) bool
        Whether each of (lateral, vertical, forward) has enough inlier segments to be observed.
    labels : (N,) int
        Per segment: 0, 1, 2 for its direction, -1 for an outlier.
    counts : (3,) int
        Inlier segments per direction.
    cov_rot : (3, 3) float64 or None
        Covariance of the rotation error ``w`` in ``R_true = R_est @ exp([w]x)``, rad^2 (body frame).
    residual_sigma : float
        Robust weighted RMS of the inlier residuals (sine of an angle).
    n_hypotheses : int
    vertical_completed : bool
        Whether the frame is the one :func:`search_vertical` found after RANSAC's winner had no
        supported vertical direction (``estimate_manhattan(complete_vertical=True)``).
    log10_nfa : (3,) float64
        Per direction, ``log10`` of its a-contrario number of false alarms (:func:`direction_log10_nfa`,
        among the ``meaningful`` segments); below 0: more inlier segments than chance explains. NaN on failure.
    other_frames : tuple of ((3, 3) float64, (3,) bool)
        The refined frame and supported directions (by the kept frame's rules) of every other restart that fitted one
        (``estimate_manhattan(restarts=...)``); empty with one start. How far they lie from the kept frame
        measures how much the estimate depends on RANSAC's draw.
    """

    success: bool
    reason: str | None
    R_cam_manhattan: np.ndarray | None
    supported: np.ndarray
    labels: np.ndarray
    counts: np.ndarray
    cov_rot: np.ndarray | None
    residual_sigma: float
    n_hypotheses: int
    vertical_completed: bool = False
    log10_nfa: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    other_frames: tuple = ()

    def vp_px(self, K: np.ndarray, axis: int) -> np.ndarray | None:
        """Vanishing point of an axis in pixels, ``(2,)`` float64 ``(u, v)``; None when it lies at infinity.

        Parameters
        ----------
        K : (3, 3) float64 camera matrix, px.
        axis : 0 lateral, 1 vertical, 2 forward.
        """
        if self.R_cam_manhattan is None:
            return None
        p = np.asarray(K, dtype=np.float64) @ self.R_cam_manhattan[:, axis]
        if abs(p[2]) < 1e-9:
            return None
        return p[:2] / p[2]


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise cross product of ``(3, B)`` arrays (or a ``(3, 1)`` column), ``(3, B)``.

    np.cross without its per-call overhead, on contiguous rows.
    """
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: ``exp([w]x)`` for ``w`` (3,) radians, (3, 3) float64.

    ``I + sin(t) / t [w]x + (1 - cos(t)) / t^2 [w]x^2`` with ``[w]x^2 = w w^T - t^2 I``, in Python floats
    (a 3-vector's numpy calls cost more than the arithmetic).
    """
    x, y, z = np.asarray(w, dtype=np.float64).reshape(3).tolist()
    t2 = x * x + y * y + z * z
    theta = math.sqrt(t2)
    if theta < 1e-12:
        return np.array([[1.0, -z, y], [z, 1.0, -x], [-y, x, 1.0]])
    a = math.sin(theta) / theta
    b = (1.0 - math.cos(theta)) / t2
    return np.array(
        [
            [1.0 + b * (x * x - t2), b * x * y - a * z, b * x * z + a * y],
            [b * x * y + a * z, 1.0 + b * (y * y - t2), b * y * z - a * x],
            [b * x * z - a * y, b * y * z + a * x, 1.0 + b * (z * z - t2)],
        ]
    )


def _inverse_sym3(H: np.ndarray, min_rel_det: float = 1e-6) -> np.ndarray | None:
    """Inverse of a symmetric positive semi-definite ``(3, 3)`` matrix by cofactors; None if near singular.

    None where ``det(H) <= min_rel_det * trace(H)^3``. Otherwise ``sigma_min / sigma_max >= det / trace^3``
    exceeds ``min_rel_det``, so a pseudo-inverse with a smaller ``rcond`` (those of :func:`refine_rotation`)
    is this inverse.
    """
    (a, b, c), (_, e, f), (_, _, i) = H.tolist()
    A, B, C = e * i - f * f, c * f - b * i, b * f - c * e
    det = a * A + b * B + c * C
    tr = a + e + i
    if not (tr > 0.0 and det > min_rel_det * tr**3):
        return None
    D, E, F = a * i - c * c, b * c - a * f, a * e - b * b
    return np.array([[A, B, C], [B, D, E], [C, E, F]]) / det


def canonical_axes(R: np.ndarray) -> np.ndarray:
    """Reorder and sign the columns of a rotation into (lateral, vertical, forward).

    Vertical is the direction closest to the image's y axis (pointing down, ``d_y > 0``); forward the
    remaining one closest to the optical axis (``d_z > 0``); lateral completes a right-handed frame.
    The result is ``R @ P`` for a signed permutation ``P = R^T R_new`` (a rotation).

    Parameters
    ----------
    R : (3, 3) float64 rotation, columns unit directions in the cam frame (any order and sign).

    Returns
    -------
    (3, 3) float64
        Columns (lateral, vertical, forward), cam frame.
    """
    # In Python floats: a 3x3 matrix's numpy calls cost more than the arithmetic. Ties go to the first
    # column, as np.argmax's do.
    (r0, r1, r2) = np.asarray(R, dtype=np.float64).tolist()
    iv = max(range(3), key=lambda i: abs(r1[i]))
    rest = [i for i in range(3) if i != iv]
    ifw = rest[0] if abs(r2[rest[0]]) >= abs(r2[rest[1]]) else rest[1]
    sv = -1.0 if r1[iv] < 0 else 1.0
    sf = -1.0 if r2[ifw] < 0 else 1.0
    v = (sv * r0[iv], sv * r1[iv], sv * r2[iv])
    f = (sf * r0[ifw], sf * r1[ifw], sf * r2[ifw])
    lat = (v[1] * f[2] - v[2] * f[1], v[2] * f[0] - v[0] * f[2], v[0] * f[1] - v[1] * f[0])  # v x f
    return np.array([[lat[0], v[0], f[0]], [lat[1], v[1], f[1]], [lat[2], v[2], f[2]]])


def assign(R: np.ndarray, rays: SegmentRays, thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Label each segment with its closest direction (column of ``R``) or -1 beyond its threshold.

    Parameters
    ----------
    R : (3, 3) float64, columns unit directions in the cam frame.
    rays : SegmentRays of N segments.
    thresholds : (N,) float64 inlier thresholds, sine of the image angle.

    Returns
    -------
    labels : (N,) int, the column of ``R`` (0..2) or -1.
    residuals : (N,) float64, the residual under the closest direction, sine of the image angle.
    """
    res = direction_residuals(R.T, rays)  # (3, N)
    labels = np.argmin(res, axis=0)
    best = res[labels, np.arange(res.shape[1])]
    labels = np.where(best < thresholds, labels, -1)
    return labels, best


def refine_rotation(
    R: np.ndarray,
    rays: SegmentRays,
    labels: np.ndarray,
    weights: np.ndarray,
    axes: np.ndarray,
    huber: float,
    iterations: int = 6,
) -> tuple[np.ndarray, np.ndarray | None, float]:
    """Robust Gauss-Newton on ``R`` over the inlier segments of the directions in ``axes``.

    Minimises ``sum_i w_i rho(n_i . R e_j(i) / s_i)`` with ``s_i = |m_i x R e_j(i)|`` held per
    iteration and ``rho`` Huber's loss (scale ``huber``; IRLS weights, Huber 1964). The update is
    ``R <- R exp([dw]x)`` (a right perturbation, see the module docstring), so ``R`` stays a rotation:
    orthogonality of the directions is exact. ``cov = sigma^2 H^-1`` from the last normal equations.

    Parameters
    ----------
    R : (3, 3) float64 rotation, body -> cam (columns the directions in the cam frame).
    rays : SegmentRays of N segments.
    labels : (N,) int, each segment's column of ``R`` (0..2) or -1 (outlier).
    weights : (N,) float64 segment weights (relative).
    axes : (k,) int, the columns whose segments are fitted.
    huber : Huber's threshold, sine of the image angle.
    iterations : Gauss-Newton steps at most.

    Returns
    -------
    R : (3, 3) float64 refined rotation.
    cov : (3, 3) float64 covariance of ``w`` in ``R_true = R exp([w]x)``, body frame, rad^2 (pseudo-inverse
        where a rotation is unobservable), or None (fewer than 3 segments).
    sigma : weighted RMS residual, sine of the image angle.
    """
    lut = np.zeros(4, dtype=bool)  # label + 1 -> used (label -1 is an outlier)
    lut[np.asarray(axes, dtype=np.intp) + 1] = True
    use = lut[labels + 1]
    if use.sum() < 3:
        return R, None, float("nan")
    n = rays.normals[use]
    m = rays.mids[use]
    j = labels[use]
    w0 = weights[use]
    # e_j x v for the axis e_j: component j+1 is -v[j+2], component j+2 is v[j+1] (indices mod 3), j is 0.
    M = len(j)
    rows3 = 3 * np.arange(M)
    fj, fj1, fj2 = rows3 + j, rows3 + (j + 1) % 3, rows3 + (j + 2) % 3  # flat indices into (M, 3) arrays
    fm = fj + 3 * M  # ... and into the midpoint rays' half of (2M, 3)
    nm = np.concatenate([n, m])  # (2M, 3): both rotated to body coordinates by one product
    H = np.eye(3)
    r = np.zeros(M)
    wr = w0
    for _ in range(iterations):
        nmb = (nm @ R).ravel()  # R^T n and R^T m, body coordinates, flat
        # n . R e_j and m . R e_j are the j-th body coordinates.
        s = np.sqrt(np.maximum(1.0 - nmb.take(fm) ** 2, 1e-12))
        r = nmb.take(fj) / s
        # r(R exp([dw]x)) = r + (R^T n) . (dw x e_j) / s = r + dw . (e_j x R^T n) / s
        J = np.zeros((M, 3))
        J.put(fj1, -nmb.take(fj2))
        J.put(fj2, nmb.take(fj1))
        J /= s[:, None]
        a = np.abs(r)
        robust = np.where(a <= huber, 1.0, huber / np.maximum(a, _EPS))
        wr = w0 * robust
        Jw = J * wr[:, None]
        H = Jw.T @ J
        g = Jw.T @ r
        H_inv = _inverse_sym3(H)
        dw = -(H_inv @ g if H_inv is not None else np.linalg.lstsq(H, g, rcond=1e-10)[0])
        R = R @ exp_so3(dw)
        if math.sqrt(float(dw @ dw)) < 1e-8:  # 6e-7 degrees: converged
            break
    dof = max(len(r) - 3, 1)
    sigma2 = float(np.sum(wr * r * r) / np.sum(wr) * len(r) / dof)
    # Weights are relative; express H in units where sigma2 is the variance of a unit-weight residual.
    H_unit = H / (np.sum(wr) / len(r))
    # Inverted with its diagonal scaled to 1 (Jacobi): at a long focal length a pitch moves the vanishing points
    # by f px while a roll turns the lines by itself, so H's diagonal spans f^2 and the plain inverse lost the
    # roll's variance (a std of 1e-12 deg at f = 1e8 px, where the lines give 0.1 deg).
    # An axis no segment constrains (one direction supported: the rotation about it) has a zero diagonal; it keeps
    # a zero row, and the pseudo-inverse its zero variance (the angle is reported unobservable), while the weak but
    # observed axes are scaled too (the unscaled pseudo-inverse cut a 3.7 deg pitch std to 2e-10 at f = 1e7 px).
    diag = np.diag(H_unit)
    observed = diag > 1e-24 * max(float(diag.max()), 1e-300)
    d = np.where(observed, np.sqrt(np.maximum(diag, 1e-300)), 1.0)
    H_scaled = np.where(np.outer(observed, observed), H_unit / np.outer(d, d), 0.0)
    H_inv = _inverse_sym3(H_scaled)
    if H_inv is None:
        H_inv = np.linalg.pinv(H_scaled, rcond=1e-9)
    cov = sigma2 * H_inv / np.outer(d, d)
    return R, cov, float(np.sqrt(sigma2))


def search_vertical(
    R: np.ndarray, rays: SegmentRays, labels: np.ndarray, thresholds: np.ndarray, weights: np.ndarray
) -> np.ndarray | None:
    """A frame with ``R``'s forward direction and the best-supported vertical direction orthogonal to it.

    Every segment not labelled forward proposes the vertical ``n_i x f`` (on its interpretation plane and
    orthogonal to the forward direction ``f``); only proposals closest to the camera's y axis count. The
    proposal with the largest weighted inlier sum among those segments wins. Returns ``[v x f, v, f]``
    (a rotation in canonical order), or None without a proposal.

    Parameters
    ----------
    R : (3, 3) float64, canonical frame (column 2 = forward), cam frame.
    rays : SegmentRays of N segments.
    labels : (N,) int, each segment's column (0..2) or -1.
    thresholds : (N,) float64 inlier thresholds, sine of the image angle.
    weights : (N,) float64 segment weights.

    Returns
    -------
    (3, 3) float64 or None
        Columns (lateral, vertical, forward), cam frame.
    """
    f = R[:, 2]
    cand = np.flatnonzero(labels != 2)
    if len(cand) < 2:
        return None
    v = _cross_rows(rays.normals[cand].T, f[:, None]).T
    nv = np.linalg.norm(v, axis=1)
    v = v / np.maximum(nv, _EPS)[:, None]
    v *= np.where(v[:, 1] < 0, -1.0, 1.0)[:, None]
    ok = (nv > 1e-6) & (np.abs(v[:, 1]) > np.maximum(np.abs(v[:, 0]), np.abs(v[:, 2])))
    if not ok.any():
        return None
    v = v[ok]
    inl = direction_residuals(v, rays.subset(cand)) < thresholds[cand]
    best = v[int(np.argmax(inl.astype(np.float64) @ weights[cand]))]
    lat = np.cross(best, f)
    return np.stack([lat / np.linalg.norm(lat), best, f], axis=1)


def chance_probability(thresholds: np.ndarray) -> np.ndarray:
    """Probability that a segment of random orientation passes within its inlier threshold of a direction.

    A segment's residual is the sine of the angle, in the image, between it and the line from its midpoint
    to the vanishing point (:func:`direction_residuals`); with its orientation uniform on ``[0, pi)`` (the
    a-contrario null model: no structure), that angle is below ``asin(t)`` with probability ``2 asin(t) / pi``.
    """
    return 2.0 * np.arcsin(np.clip(thresholds, 0.0, 1.0)) / math.pi


def direction_log10_nfa(
    labels: np.ndarray, thresholds: np.ndarray, n_tests: int, use: np.ndarray | None = None
) -> np.ndarray:
    """``log10`` of each direction's a-contrario number of false alarms, ``(3,)`` float64.

    Among the segments ``use`` (default all), direction ``j`` has ``n_j`` inliers (``labels == j``); if the
    segments' orientations were random (:func:`chance_probability` each, independently), their count would
    reach ``n_j`` with probability at most ``exp(-mu) (e mu / n_j) ** n_j`` for ``n_j > mu = sum p_i``
    (Chernoff's bound for a sum of independent Bernoulli variables; Mitzenmacher & Upfal, *Probability and
    Computing*, 2005, thm. 4.4), and ``NFA = n_tests`` times that (Desolneux, Moisan & Morel, *From Gestalt
    Theory to Image Analysis*, 2008). Below 0: the direction is more than chance. ``n_tests``: the directions
    the search tried, three per RANSAC hypothesis.
    """
    use = np.ones(len(labels), dtype=bool) if use is None else np.asarray(use, dtype=bool)
    mu = float(np.sum(chance_probability(thresholds[use])))
    lab = labels[use]
    n = np.bincount(lab[lab >= 0], minlength=3)[:3].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_tail = np.where(n > mu, -mu + n * (1.0 + math.log(max(mu, 1e-300)) - np.log(np.maximum(n, 1.0))), 0.0)
    return math.log10(max(n_tests, 1)) + log_tail / math.log(10.0)


@dataclass(frozen=True)
class _Start:
    """One RANSAC run of :func:`estimate_manhattan` and its refined frame (``fit`` None: ``reason`` says why)."""

    n_hypotheses: int
    reason: str | None
    fit: tuple | None = None  # (R, supported, labels, counts, cov, sigma)
    completed: bool = False
    cost: float = math.inf


def estimate_manhattan(
    rays: SegmentRays,
    rng: np.random.Generator | int,
    inlier_px: float = 2.0,
    min_inlier_sin: float = np.sin(np.radians(0.5)),
    max_inlier_sin: float = np.sin(np.radians(3.0)),
    max_hypotheses: int = 512,
    min_hypotheses: int = 128,
    min_vp_inliers: int = 6,
    min_vp_support: float = 0.05,
    weight_power: float = 2.0,
    refine_rounds: int = 2,
    fit_lateral: bool = True,
    ransac_segments: int | None = None,
    preview_segments: int | None = None,
    preview_keep: float = 0.125,
    complete_vertical: bool = False,
    meaningful: np.ndarray | None = None,
    restarts: int = 1,
) -> VanishingResult:
    """Fit three orthogonal vanishing directions to lifted segments.

    Parameters
    ----------
    rays : SegmentRays of N segments.
    rng : numpy Generator (seeded by the caller), or an int seed.
    inlier_px : float
        Endpoint tolerance, px: a segment of length L is an inlier below an image angle of about
        ``inlier_px / L`` (clipped to ``[min_inlier_sin, max_inlier_sin]``).
    max_hypotheses, min_hypotheses : RANSAC hypotheses at most / at least (adaptive stop between).
    min_vp_inliers : a direction with fewer inlier segments is not observed.
    min_vp_support : float
        Nor is a direction whose inlier segments make less than this fraction of the total length
        of all inlier segments: once two directions are fixed, the third has a free angle about them,
        and a handful of stray short segments always fits some angle.
    weight_power : float
        Segment weight ``(L / L_max) ** weight_power`` (2 = inverse variance of the angle) in the
        refinement, the vertical search and the final MSAC comparison (the labelling is by thresholds alone);
        RANSAC scores with its square root.
    refine_rounds : refine, re-assign inliers, refine again.
    fit_lateral : bool
        Let the lateral direction's segments pull on the rotation. False: when the vertical and
        forward directions are both observed, only they are fitted (the lateral one follows by
        orthogonality and still labels its segments); for scenes whose cross-road lines are not
        orthogonal to the road (roofs, side streets, vehicles at an angle).
    ransac_segments : int, optional
        Draw and score the hypotheses on this many of the longest segments only (speed); labelling
        and refinement always use every segment.
    preview_segments : int, optional
        Preemptive scoring (:func:`geomono.ransac.ransac`'s ``preview``): each batch of hypotheses is
        first scored on this many of the longest segments (they carry most of the length-weighted
        cost), and only its best ``preview_keep`` fraction on all of them.
    complete_vertical : bool
        When the refined frame has a supported forward direction but no supported vertical one, search
        the vertical direction orthogonal to the forward one (:func:`search_vertical`), refine from that
        frame, and keep it when both directions are supported there and its MSAC cost on all segments is
        lower (``AttitudeConfig`` turns this on by default).
    meaningful : (N,) bool, optional
        The segments that count in each direction's significance (``VanishingResult.log10_nfa``), e.g. those
        that pass an a-contrario alignment test; default all. The fit uses every segment either way.
    restarts : int
        Independent RANSAC runs (generators spawned from ``rng``; 1: ``rng`` itself), each winner refined (and
        completed); the frame of lowest MSAC cost on all segments after refinement is kept. Its significance
        counts the hypotheses of every run.

    Where exactly two directions are supported, each must also be more than chance (``log10_nfa < 0``), or it
    is not supported: the angle of the second about the first was free.
    """
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 1:
        raise ValueError(f"estimate_manhattan: restarts must be an integer >= 1, got {restarts!r}")
    rng = np.random.default_rng(rng)  # a Generator comes back as it is
    N = len(rays)
    empty_labels = -np.ones(N, dtype=int)

    def fail(reason: str, hyp: int = 0) -> VanishingResult:
        return VanishingResult(
            False, reason, None, np.zeros(3, bool), empty_labels, np.zeros(3, int), None, np.nan, hyp
        )

    if N < 3:
        return fail(f"too few segments ({N})")
    L = rays.lengths_px
    thresholds = np.clip(inlier_px / np.maximum(L, 1e-6), min_inlier_sin, max_inlier_sin)
    weights = (L / L.max()) ** weight_power
    sub = np.arange(N)
    if ransac_segments is not None and N > ransac_segments:
        sub = np.sort(np.argsort(-L, kind="stable")[:ransac_segments])
    sub_rays = rays.subset(sub)
    preview = None
    if preview_segments is not None and len(sub) > preview_segments:
        top = np.sort(np.argsort(-L[sub], kind="stable")[:preview_segments])
        preview = (sub_rays.subset(top), top)

    def support(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        counts = np.bincount(labels[labels >= 0], minlength=3)
        length = np.bincount(labels[labels >= 0], weights=L[labels >= 0], minlength=3)
        return counts, (counts >= min_vp_inliers) & (length >= min_vp_support * max(length.sum(), 1e-9))

    def refine_from(R: np.ndarray, labels: np.ndarray, residuals: np.ndarray):
        """The refinement rounds from a frame, its labels and residuals: ``(R, labels, residuals, cov, sigma)``."""
        cov, sigma = None, float("nan")
        for _ in range(max(refine_rounds, 1)):
            counts, supported = support(labels)
            axes = np.flatnonzero(supported)
            if not fit_lateral and supported[1] and supported[2]:
                axes = np.array([1, 2])
            if len(axes) == 0:
                break
            R_body, cov, sigma = refine_rotation(R, rays, labels, weights, axes, huber=float(np.median(thresholds)))
            R = canonical_axes(R_body)
            if cov is not None:
                # Same rotation, columns permuted: R = R_body P, so w' = P^T w and cov' = P^T cov P.
                P = np.round(R_body.T @ R)
                cov = P.T @ cov @ P
            labels, residuals = assign(R, rays, thresholds)
        return R, labels, residuals, cov, sigma

    def msac_cost(residuals: np.ndarray) -> float:
        """A frame's MSAC cost on every segment from its ``assign`` residuals, weights ``L^2`` by default.

        With the thresholds ``inlier_px / L``, each segment then costs about its end points' squared
        distance in px, capped at ``inlier_px^2``.
        """
        return float(np.minimum(residuals * residuals, thresholds * thresholds) @ weights)

    def one_start(gen: np.random.Generator) -> _Start:
        """RANSAC with ``gen``, its winner refined (and the vertical completed); a failed start says why."""
        result = ransac(
            ManhattanModel(),
            sub_rays,
            len(sub),
            thresholds[sub],
            gen,
            max_hypotheses=max_hypotheses,
            min_hypotheses=min(min_hypotheses, max_hypotheses),
            weights=np.sqrt(weights[sub]) if weight_power > 0 else None,
            sample_p=L[sub],
            min_inliers=min_vp_inliers,
            preview=preview,
            preview_keep=preview_keep,
            batch_size=512 if preview is not None else 128,
        )
        if not result.success:
            return _Start(result.n_hypotheses, result.reason or "no consensus")
        R = canonical_axes(result.params)
        R, labels, residuals, cov, sigma = refine_from(R, *assign(R, rays, thresholds))
        counts, supported = support(labels)
        completed = False
        if complete_vertical and supported[2] and not supported[1]:
            # RANSAC's winner left the vertical direction without support (its lateral segments, say shadows
            # across the road, pulled the frame away from the vertical ones): search the vertical orthogonal
            # to the forward direction among the other segments, and keep that frame where both directions are
            # supported and it fits all segments better (a lower MSAC cost) than the frame it replaces.
            R_v = search_vertical(R, rays, labels, thresholds, weights)
            if R_v is not None:
                found = refine_from(R_v, *assign(R_v, rays, thresholds))
                if all(support(found[1])[1][1:]) and msac_cost(found[2]) < msac_cost(residuals):
                    R, labels, residuals, cov, sigma = found
                    counts, supported = support(labels)
                    completed = True
        if not supported.any():
            return _Start(result.n_hypotheses, f"no vanishing point with {min_vp_inliers} inlier segments")
        fit = (R, supported, labels, counts, cov, sigma)
        return _Start(result.n_hypotheses, None, fit, completed, msac_cost(residuals))

    # Restarts: independent RANSAC runs, each winner refined; the lowest MSAC cost after refinement is kept. Where
    # the segments admit frames of about equal cost (a few leaning poles, two road directions), one run's winner
    # depends on its draw, and a refined cost compares the frames better than RANSAC's (BENCHMARKS.md).
    starts = [one_start(g) for g in ([rng] if restarts == 1 else rng.spawn(restarts))]
    n_hypotheses = sum(start.n_hypotheses for start in starts)
    fitted = [start for start in starts if start.fit is not None]
    if not fitted:
        return fail(starts[0].reason, n_hypotheses)
    best = min(fitted, key=lambda start: start.cost)  # (the first of equal costs)

    def significant(fit: tuple) -> tuple[np.ndarray, np.ndarray]:
        """A frame's directions that count, and their ``log10_nfa``."""
        supported, labels = fit[1], fit[2]
        nfa = direction_log10_nfa(labels, thresholds, 3 * n_hypotheses, meaningful)
        if supported.sum() == 2:
            # With two directions, the second's angle about the first was free, and the search tries every
            # angle: a handful of stray segments fits one (a forward-only drawing read a lateral family of 7
            # once four restarts had looked). Each counts only where its inliers are more than chance.
            supported = supported & (nfa < 0.0)
        return supported, nfa

    R, _, labels, counts, cov, sigma = best.fit
    supported, nfa = significant(best.fit)
    if not supported.any():
        return fail("no vanishing point more than chance alignments explain", n_hypotheses)
    others = tuple((start.fit[0], significant(start.fit)[0]) for start in fitted if start is not best)
    return VanishingResult(
        True, None, R, supported, labels, counts, cov, sigma, n_hypotheses, best.completed, nfa, others
    )


def refine_direction(
    d0: np.ndarray, rays: SegmentRays, mask: np.ndarray, weights: np.ndarray, iterations: int = 3
) -> tuple[np.ndarray, np.ndarray | None]:
    """Least-squares vanishing direction of the selected segments alone (no orthogonality).

    Minimises ``sum_i w_i (n_i . d)^2 / s_i^2`` over unit ``d`` (``s_i = |m_i x d|`` held per
    iteration): the smallest eigenvector of ``M = sum_i (w_i / s_i^2) n_i n_i^T``. Its covariance,
    to first order, is ``sigma^2 sum_k e_k e_k^T / (lambda_k - lambda_0)`` over the two other
    eigenvectors, with ``sigma^2 = lambda_0 / (n - 2)`` per unit weight (weights normalised to mean 1):
    ``2 (M - lambda_0 I)`` is the Hessian of ``d^T M d`` on the unit sphere at ``e_0``, restricted to its
    tangent plane, and ``lambda_0`` the weighted residual sum over ``n - 2`` degrees of freedom (cf.
    Kanatani, *Statistical Optimization for Geometric Computation*, 1996, on the covariance of eigenvector
    fits).

    Parameters
    ----------
    d0 : (3,) float64 unit direction, cam frame (the start, and the sign of the result).
    rays : SegmentRays of N segments.
    mask : (N,) bool, the segments fitted.
    weights : (N,) float64 segment weights (relative).

    Returns
    -------
    d : (3,) float64 unit direction, cam frame, sign as ``d0``.
    cov : (3, 3) float64 covariance of ``d`` (rank 2, tangent to the sphere), or None for < 3 segments.
    """
    d = np.asarray(d0, dtype=np.float64)
    if mask.sum() < 3:
        return d, None
    n = rays.normals[mask]
    m = rays.mids[mask]
    w = weights[mask] / np.mean(weights[mask])
    ev = evec = None
    for _ in range(iterations):
        s2 = np.maximum(1.0 - (m @ d) ** 2, 1e-12)
        M = (n * (w / s2)[:, None]).T @ n
        ev, evec = np.linalg.eigh(M)
        d_new = evec[:, 0]
        d = d_new if d_new @ d >= 0 else -d_new
    sigma2 = max(ev[0], 0.0) / max(len(w) - 2, 1)
    cov = sigma2 * sum(np.outer(evec[:, k], evec[:, k]) / max(ev[k] - ev[0], 1e-18) for k in (1, 2))
    return d, cov
