"""Metrics of the 2-D generalization benchmark and a trajectory distance.

The three adaptation metrics are those of Li & Figueroa (2023) as written in the
paper's eq. 11: how well the adapted trajectory ``xi`` leaves along the start
frame's heading, enters along the goal frame's heading, and meets both origins.

Two more read what eq. 11 does not (DESIGN.md, "The 2-D generalization
benchmark"):

* the cosines at more than one chord length ``k``: the reference direction is
  the demonstration's own chord over ``k`` samples turned by the frame's turn
  (``R(theta'_s - theta_s) (q_k - q_0)`` at the start), which at ``k = 5`` is the
  frame's heading itself -- a method must keep the demonstrated departure and
  approach, not only its first few samples;
* the shape error: the RMS distance between the adapted trajectory and the
  demonstration after the best similarity transform (rotation, uniform scale,
  translation; Procrustes [3]_) of the former onto the latter.

References
----------
.. [1] Li, T., Figueroa, N. (2023). Task generalization with stability guarantees
   via elastic dynamical system motion policies. Conference on Robot Learning
   (CoRL), PMLR 229.
.. [2] Sakoe, H., Chiba, S. (1978). Dynamic programming algorithm optimization for
   spoken word recognition. IEEE Trans. ASSP, 26(1), 43-49.
.. [3] Umeyama, S. (1991). Least-squares estimation of transformation parameters
   between two point patterns. IEEE Trans. PAMI, 13(4), 376-380.
"""

from __future__ import annotations

import numpy as np

from drake_lfd.compare.frames import HEADING_LAG, Frame2D
from drake_lfd.errors import DrakeLfdError

#: Chord lengths (samples) at which the cosines are reported; the first is eq. 11's.
CHORD_LAGS = (5, 10, 20)


def _cosine(u: np.ndarray, v: np.ndarray) -> float:
    nu, nv = np.linalg.norm(u), np.linalg.norm(v)
    if nu == 0.0 or nv == 0.0:
        return float("nan")  # no direction: the metric is undefined, not 0 or 1
    return float(np.dot(u, v) / (nu * nv))


def start_cosine(xi: np.ndarray, start: Frame2D, k: int = HEADING_LAG) -> float:
    """``cos_s = cos angle(xi_k - xi_0, heading of the start frame)`` (eq. 11)."""
    xi = np.asarray(xi, dtype=float)
    return _cosine(xi[k] - xi[0], start.heading)


def goal_cosine(xi: np.ndarray, goal: Frame2D, k: int = HEADING_LAG) -> float:
    """``cos_g = cos angle(xi_N - xi_{N-k}, heading of the goal frame)`` (eq. 11)."""
    xi = np.asarray(xi, dtype=float)
    return _cosine(xi[-1] - xi[-1 - k], goal.heading)


def endpoint_distance(xi: np.ndarray, start: Frame2D, goal: Frame2D) -> float:
    """``D = |xi_0 - P_s| + |xi_N - P_e|`` (eq. 11), in the demo's units."""
    xi = np.asarray(xi, dtype=float)
    return float(np.linalg.norm(xi[0] - start.origin) + np.linalg.norm(xi[-1] - goal.origin))


def _rotation(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def chord_cosines(xi: np.ndarray, demo: np.ndarray, demo_frames, frames, k: int) -> tuple[float, float]:
    """Start and goal cosines at chord length ``k`` against the turned demonstration.

    ``cos_s(k) = cos angle(xi_k - xi_0, R(theta'_s - theta_s) (q_k - q_0))`` and
    ``cos_g(k) = cos angle(xi_N - xi_{N-k}, R(theta'_g - theta_g) (q_N - q_{N-k}))``.

    Parameters
    ----------
    xi, demo : ndarray, shape (N, 2)
        Adapted trajectory and the demonstration.
    demo_frames : (Frame2D, Frame2D)
        The demonstration's own start and goal frames.
    frames : (Frame2D, Frame2D)
        The frames ``xi`` was adapted to.
    k : int
        Chord length in samples, ``1 <= k < N``.
    """
    xi = np.asarray(xi, dtype=float)
    demo = np.asarray(demo, dtype=float)
    if not 1 <= int(k) < len(demo):
        raise DrakeLfdError(f"k must be in [1, {len(demo) - 1}], got {k}")
    ref_s = _rotation(frames[0].theta - demo_frames[0].theta) @ (demo[k] - demo[0])
    ref_g = _rotation(frames[1].theta - demo_frames[1].theta) @ (demo[-1] - demo[-1 - k])
    return _cosine(xi[k] - xi[0], ref_s), _cosine(xi[-1] - xi[-1 - k], ref_g)


def shape_error(xi: np.ndarray, demo: np.ndarray) -> float:
    """RMS distance to the demo after the best similarity alignment of ``xi`` (Procrustes).

    ``min over s > 0, R in SO(2), c of sqrt(mean_i |s R xi_i + c - q_i|^2)``,
    in the demonstration's units; reflections are not allowed. Computed in
    closed form from the SVD of the centred cross-covariance (Umeyama 1991).

    Parameters
    ----------
    xi, demo : ndarray, shape (N, 2)
    """
    a = np.asarray(xi, dtype=float)
    b = np.asarray(demo, dtype=float)
    if a.shape != b.shape or a.ndim != 2:
        raise DrakeLfdError(f"xi and demo must have the same shape (N, d), got {a.shape} and {b.shape}")
    a0, b0 = a - a.mean(axis=0), b - b.mean(axis=0)
    var_a = float(np.sum(a0**2))
    if var_a == 0.0:
        return float(np.sqrt(np.mean(np.sum(b0**2, axis=1))))  # a point: the best is its centroid
    u, sv, vt = np.linalg.svd(b0.T @ a0)
    sign = np.ones(a.shape[1])
    sign[-1] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rot = (u * sign) @ vt
    scale = float(np.sum(sv * sign)) / var_a
    resid = scale * a0 @ rot.T - b0
    return float(np.sqrt(np.mean(np.sum(resid**2, axis=1))))


def adaptation_metrics(xi: np.ndarray, start: Frame2D, goal: Frame2D,
                       k: int = HEADING_LAG, demo: np.ndarray | None = None,
                       demo_frames=None, lags=CHORD_LAGS) -> dict:
    """The eq.-11 metrics of one adapted trajectory, and with ``demo`` the chord cosines and shape error.

    Parameters
    ----------
    xi : ndarray, shape (N, 2)
        Adapted trajectory.
    start, goal : Frame2D
        The frames it was adapted to.
    k : int
        Heading lag in samples (eq. 11).
    demo : ndarray, shape (N, 2), optional
        The demonstration; adds ``cos_s_<k>``, ``cos_g_<k>`` for every ``k`` in
        ``lags`` (:func:`chord_cosines`) and ``shape_err`` (:func:`shape_error`).
    demo_frames : (Frame2D, Frame2D)
        The demonstration's own frames (needed with ``demo``).

    Returns
    -------
    dict
        ``{"cos_s": float, "cos_g": float, "D": float}`` plus the above.
    """
    out = {
        "cos_s": start_cosine(xi, start, k),
        "cos_g": goal_cosine(xi, goal, k),
        "D": endpoint_distance(xi, start, goal),
    }
    if demo is not None:
        if demo_frames is None:
            raise DrakeLfdError("demo_frames is needed with demo")
        for lag in lags:
            out[f"cos_s_{lag}"], out[f"cos_g_{lag}"] = chord_cosines(xi, demo, demo_frames, (start, goal), lag)
        out["shape_err"] = shape_error(xi, demo)
    return out


def dtw_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Dynamic-time-warping distance between two trajectories [2]_.

    The local cost is the Euclidean distance between samples; steps are
    (1, 0), (0, 1) and (1, 1) without a window. The returned value is the
    accumulated cost of the optimal alignment divided by ``len(a) + len(b)``,
    so that it reads as a mean point distance.

    Parameters
    ----------
    a : ndarray, shape (N, D)
    b : ndarray, shape (M, D)

    Returns
    -------
    float
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    n, m = len(a), len(b)
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    # Sweep anti-diagonals i + j = s: every cell of one depends only on the two
    # previous ones, so each diagonal is one vectorized step.
    for s in range(2, n + m + 1):
        i = np.arange(max(1, s - m), min(n, s - 1) + 1)
        j = s - i
        best = np.minimum(np.minimum(acc[i - 1, j - 1], acc[i - 1, j]), acc[i, j - 1])
        acc[i, j] = cost[i - 1, j - 1] + best
    return float(acc[n, m] / (n + m))
