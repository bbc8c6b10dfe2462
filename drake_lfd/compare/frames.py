"""Task frames in the plane and the Gaussian algebra of task-parameterized models.

A task frame is a rigid transform ``(A, b)`` of the plane: ``A`` a rotation by the
frame's heading ``theta`` and ``b`` its origin. Task-parameterized models
(Calinon 2016) learn in each frame's local coordinates ``x_local = A^T (x - b)``
and, for new frames ``(A', b')``, map each frame's local Gaussian to the world,
``N(A' mu + b', A' Sigma A'^T)``, and fuse the frames by the product of Gaussians.

References
----------
.. [1] Calinon, S. (2016). A tutorial on task-parameterized movement learning and
   retrieval. Intelligent Service Robotics, 9(1), 1-29. DOI: 10.1007/s11370-015-0187-9
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drake_lfd.errors import DrakeLfdError
from drake_lfd.frame_prior import se2

#: Samples between a trajectory's end and the point that defines its heading
#: (DESIGN.md: k = 5 on a 200-sample trajectory).
HEADING_LAG = 5


@dataclass(frozen=True)
class Frame2D:
    """A task frame: an origin the motion starts (or ends) at and a heading.

    Parameters
    ----------
    x, y : float
        Origin of the frame, in the demonstration's (normalized) units.
    theta : float
        Heading in radians: the direction the motion leaves (start frame) or
        enters (goal frame) along.

    Raises
    ------
    DrakeLfdError
        If any of ``x``, ``y``, ``theta`` is not a finite number.
    """

    x: float
    y: float
    theta: float

    def __post_init__(self):
        for name in ("x", "y", "theta"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise DrakeLfdError(f"Frame2D.{name} must be a number, got {value!r}") from None
            if not math.isfinite(value):
                raise DrakeLfdError(f"Frame2D.{name} must be finite, got {value!r}")
            object.__setattr__(self, name, value)

    @property
    def origin(self) -> np.ndarray:
        """Origin ``b`` as an array of shape (2,)."""
        return np.array([self.x, self.y])

    @property
    def heading(self) -> np.ndarray:
        """Unit heading vector ``(cos theta, sin theta)``, shape (2,)."""
        return np.array([math.cos(self.theta), math.sin(self.theta)])

    @property
    def rotation(self) -> np.ndarray:
        """Rotation ``A`` of shape (2, 2) whose first column is the heading."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return np.array([[c, -s], [s, c]])

    @property
    def matrix(self) -> np.ndarray:
        """The frame as a homogeneous 3x3 transform of SE(2) (local -> world)."""
        return se2(self.x, self.y, self.theta)

    def transform_to(self, other: "Frame2D") -> np.ndarray:
        """The rigid motion (3x3) carrying this frame onto ``other``: ``X_other X_self^-1``."""
        # Closed form of X_o X_s^-1 in SE(2): rotation by the turn, then the origins matched.
        turn = other.theta - self.theta
        c, s = math.cos(turn), math.sin(turn)
        return np.array([[c, -s, other.x - (c * self.x - s * self.y)],
                         [s, c, other.y - (s * self.x + c * self.y)], [0.0, 0.0, 1.0]])

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """Express world points (..., 2) in this frame: ``A^T (x - b)``."""
        return (np.asarray(points, dtype=float) - self.origin) @ self.rotation

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Map local points (..., 2) to the world: ``A x + b``."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.origin

    def covariance_to_world(self, cov: np.ndarray) -> np.ndarray:
        """Rotate local covariances (..., 2, 2) to the world: ``A Sigma A^T``."""
        a = self.rotation
        return a @ np.asarray(cov, dtype=float) @ a.T

    def moved(self, dx: float, dy: float, dtheta: float) -> "Frame2D":
        """This frame translated by ``(dx, dy)`` and its heading turned by ``dtheta``."""
        return Frame2D(self.x + dx, self.y + dy, self.theta + dtheta)


def heading_angle(vector: np.ndarray) -> float:
    """Angle in radians of a 2-D vector (``atan2(y, x)``)."""
    return math.atan2(float(vector[1]), float(vector[0]))


def demo_frames(demo: np.ndarray, k: int = HEADING_LAG) -> tuple[Frame2D, Frame2D]:
    """Start and goal task frames of a demonstration (DESIGN.md).

    Parameters
    ----------
    demo : ndarray, shape (N, 2)
        The demonstration, already validated (see
        :func:`drake_lfd.compare.demos.validate_demo`).
    k : int
        Heading lag in samples.

    Returns
    -------
    start, goal : Frame2D
        ``(q_0, heading of q_k - q_0)`` and ``(q_N, heading of q_N - q_{N-k})``.
    """
    demo = np.asarray(demo, dtype=float)
    start = Frame2D(demo[0, 0], demo[0, 1], heading_angle(demo[k] - demo[0]))
    goal = Frame2D(demo[-1, 0], demo[-1, 1], heading_angle(demo[-1] - demo[-1 - k]))
    return start, goal


def product_of_gaussians(means: np.ndarray, covs: np.ndarray, jitter: float = 1e-12):
    """Fuse per-frame Gaussians by their product (Calinon 2016, eq. 3).

    ``Sigma = (sum_j Sigma_j^-1)^-1`` and ``mu = Sigma sum_j Sigma_j^-1 mu_j``.

    Parameters
    ----------
    means : ndarray, shape (P, ..., D)
        Mean of each of the P frames' Gaussians, batched over ``...``.
    covs : ndarray, shape (P, ..., D, D)
        Their covariances.
    jitter : float
        Added to the diagonals before inversion.

    Returns
    -------
    mean : ndarray, shape (..., D)
    cov : ndarray, shape (..., D, D)

    Raises
    ------
    numpy.linalg.LinAlgError
        If a covariance (or their precision sum) is singular.
    """
    means = np.asarray(means, dtype=float)
    covs = np.asarray(covs, dtype=float)
    eye = np.eye(covs.shape[-1])
    precisions = np.linalg.inv(covs + jitter * eye)
    precision = precisions.sum(axis=0)
    cov = np.linalg.inv(precision)
    info = np.einsum("p...ij,p...j->...i", precisions, means)
    mean = np.einsum("...ij,...j->...i", cov, info)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    return mean, cov


def fuse_local_gaussians(frames, local_mean: np.ndarray, local_var: np.ndarray):
    """The product of each frame's local Gaussians, taken to the world frame.

    The task-parameterized GPR and ProMP keep, per frame, a local mean and an
    independent (diagonal) variance per step; a frame maps them to the world
    (``mu_j = A_j m_j + b_j``, ``Sigma_j = A_j diag(v_j) A_j^T``) and the product
    of Gaussians fuses the frames.

    Parameters
    ----------
    frames : sequence of Frame2D, length P
    local_mean, local_var : ndarray, shape (P, N, 2)

    Returns
    -------
    mean : ndarray, shape (N, 2)
    cov : ndarray, shape (N, 2, 2)
    """
    means = np.empty_like(local_mean)
    covs = np.empty((len(frames), local_mean.shape[1], 2, 2))
    for j, frame in enumerate(frames):
        means[j] = frame.to_world(local_mean[j])
        a = frame.rotation
        covs[j] = np.einsum("ik,nk,jk->nij", a, local_var[j], a)
    return product_of_gaussians(means, covs)
