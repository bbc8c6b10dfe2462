"""The approach to a box that is already moving: the grasp via-point carries the box's velocity.

:class:`~drake_lfd.perception.follower.ApproachReplanner` conditions the
approach on the pre-grasp and the grasp via-poses the tracked box gives now,
so the palm reaches the grasp pose exactly -- but with the demonstration's
velocity there (the demonstrated palm stood still at the grasp).  When the
person already moves the box, the palm then meets a moving box standing
still, and the first carry ticks catch up.  :class:`MovingGraspReplanner`
adds a velocity via-point at the grasp time (eq. 7-8 with a derivative row,
:mod:`drake_lfd.kernels`): the palm's grasp point's velocity on the box,
``v_box + w_box x (p_palm - p_box)`` and ``w_box``, from the fused box
estimate (:func:`drake_lfd.perception.fusion.velocity_at`).  Like the grasp
via-pose, it takes the estimate's current value while the grasp is more than
a tick ahead, and keeps its last value once frozen.

The grasp via-pose the box gives now is where the box *is*; the palm gets
there at the grasp time, when the moving box is further on.  Conditioned on
where it is, every tick's plan falls short by the box's motion until then,
and the shortfall piles up into the last ticks (the palm then arrives at up
to 2.7 times the box's speed).  So the live via-poses (pre-grasp and grasp)
are carried forward with the box's velocity to their via times, but by at
most ``lead`` seconds (a constant-velocity prediction is not to be trusted
far ahead; a person stops): in the last ``lead`` seconds of the approach the
plan aims where the box will be.

The rows are in the primitive's position + tangent coordinates (the
rotation vector of ``q_ref^-1 q``); an angular velocity ``w`` (world frame)
at orientation ``q`` is the tangent rate ``J_r^-1(phi) R(q)^T w`` there
(``J_r`` the right Jacobian of SO(3) at the tangent point ``phi``).
The velocity is per unit of the primitive's phase, which advances at the
safety filter's speed scale: the palm meets the box's velocity when the
scale is 1 (tracking), and proportionally less while it ramps.

Pure numpy (no Drake).
"""

from __future__ import annotations

import numpy as np

from drake_lfd.errors import DrakeLfdError
from drake_lfd.pathwise import Anchor, PathwiseAdapter
from drake_lfd.perception import scalar_se3 as ss
from drake_lfd.perception.follower import ApproachReplanner, increment_pose7
from drake_lfd.trajectory import PoseTrajectory

_Q_ID = np.array([0.0, 0.0, 0.0, 1.0])
_Q_ID_T = (0.0, 0.0, 0.0, 1.0)


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def inverse_right_jacobian(phi) -> np.ndarray:
    """``J_r^-1(phi)`` (3, 3) of SO(3): maps a body angular velocity to the rate of the rotation vector phi."""
    phi = np.asarray(phi, float)
    th = float(np.linalg.norm(phi))
    S = _skew(phi)
    if th < 1e-6:
        return np.eye(3) + 0.5 * S + S @ S / 12.0
    c = 1.0 / th ** 2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
    return np.eye(3) + 0.5 * S + c * (S @ S)


class MovingGraspReplanner(ApproachReplanner):
    """:class:`ApproachReplanner` whose grasp via-point also carries a velocity (see the module docstring).

    Parameters are those of :class:`ApproachReplanner`, and ``lead``: how far
    ahead (s) the live via-poses are carried with the box's velocity.
    :meth:`step_moving` takes the grasp's velocity (6,) -- linear (m/s) and
    angular (rad/s, world) -- the estimate gives now, and the one used last tick.
    """

    def __init__(self, primitive, via_times, t_grid, lead: float = 0.5):
        super().__init__(primitive, via_times, t_grid)
        if not (np.isfinite(lead) and lead >= 0):
            raise DrakeLfdError(f"lead: expected a non-negative time, s, got {lead!r}")
        self.lead = float(lead)
        # The base-kernel process with a derivative row at the grasp, all six coordinates.
        self._vad = PathwiseAdapter(self.primitive.gmp, self.t_grid, self.via_times, [self.t_grasp])
        self._q_ref = tuple(np.asarray(self.primitive.q_ref, float).tolist())

    def tangent_velocity(self, pose, velocity) -> np.ndarray:
        """Rates (6,) of the position + tangent coordinates of a pose (7,) moving with ``velocity`` (6,)."""
        pose, velocity = np.asarray(pose, float), np.asarray(velocity, float)
        if velocity.shape != (6,) or not np.all(np.isfinite(velocity)):
            raise DrakeLfdError(f"velocity: expected a finite (6,) linear + angular velocity, got {velocity!r}")
        # One pose, on floats (drake_lfd.perception.scalar_se3: the numpy path's arithmetic, bitwise).
        q = pose[3:].tolist()
        phi = np.array(ss.log_map(q, self._q_ref))
        w_body = np.array(ss.quat_rotate((-q[0], -q[1], -q[2], q[3]), velocity[3:].tolist()))
        return np.concatenate([velocity[:3], inverse_right_jacobian(phi) @ w_body])

    def condition_moving(self, via_poses, grasp_velocity, anchor_phase=None, anchor_pose=None) -> np.ndarray:
        """Adapted poses (Q, 7) through the via-poses (V, 7), the grasp velocity (6,) and the anchor if given."""
        via_poses = np.asarray(via_poses, float)
        if via_poses.shape != (self.via_times.size, 7):
            raise DrakeLfdError(f"via_poses: expected shape ({self.via_times.size}, 7), got {via_poses.shape}")
        vel = self.tangent_velocity(via_poses[-1], grasp_velocity)[None]
        anchor = None
        if anchor_phase is not None and self.anchored(anchor_phase):
            ta = min(max(float(anchor_phase), 0.0), self.t_grasp)  # np.clip's value
            # The anchor's tangent with the via-poses' (one call; each row's arithmetic is its own).
            six = self._tangent(np.vstack([via_poses, np.asarray(anchor_pose, float)[None]]))
            six, anchor = six[:-1], Anchor(ta, six[-1])
        else:
            six = self._tangent(via_poses)
        # The library's bordered update (the anchor's row batched over dimensions), on its trusted path: the
        # rows were checked here (finite poses, a finite velocity, the anchor clipped into the span) and the
        # arithmetic is the validating path's, bitwise.
        return self.primitive.to_pose7(self._vad.condition_trusted(six, vel, anchor))

    def carried(self, vias, grasp_velocity, phase: float) -> np.ndarray:
        """The via-poses (V, 7) after the first, moved rigidly with the grasp's velocity to their via times
        (at most ``lead`` ahead of ``phase``)."""
        vias = np.array(vias, float, copy=True)
        v, w = np.asarray(grasp_velocity[:3], float), np.asarray(grasp_velocity[3:], float)
        g = vias[-1].copy()
        dt = np.clip(self.via_times - phase, 0.0, self.lead)
        dt[0] = 0.0
        k = np.flatnonzero(dt != 0.0)
        if k.size:
            # Row by row on floats (drake_lfd.perception.scalar_se3: the numpy path's arithmetic, bitwise).
            gl, vl, wl = g.tolist(), v.tolist(), w.tolist()
            for i in k.tolist():
                d = float(dt[i])
                row = vias[i].tolist()
                turn = ss.exp_map((wl[0] * d, wl[1] * d, wl[2] * d), _Q_ID_T)
                r = ss.quat_rotate(turn, (row[0] - gl[0], row[1] - gl[1], row[2] - gl[2]))
                vias[i, :3] = (gl[0] + vl[0] * d + r[0], gl[1] + vl[1] * d + r[1], gl[2] + vl[2] * d + r[2])
                vias[i, 3:] = ss.quat_multiply(turn, row[3:])
        return vias

    def step_moving(self, live_vias, used_vias, live_velocity, used_velocity, anchor_phase: float, anchor_pose,
                    phase: float):
        """One tick, as :meth:`ApproachReplanner.step`, with the grasp's velocity.

        Returns ``(used, used_velocity, poses, anchored, command)``: the grasp
        velocity is live (the estimate's now) while the grasp via-point is, and
        frozen with it.
        """
        anchor_pose = np.asarray(anchor_pose, float)
        live = self.live(anchor_phase)
        live_velocity = np.asarray(live_velocity, float)
        ahead = self.carried(live_vias, live_velocity, phase)  # the vias are the box now, at this phase
        used = np.where(live[:, None], ahead, np.asarray(used_vias, float))
        vel = live_velocity if live[-1] else np.asarray(used_velocity, float)
        anchored = self.anchored(anchor_phase)
        poses = self.condition_moving(used, vel, anchor_phase if anchored else None, anchor_pose)
        traj = PoseTrajectory(self.t_grid, poses)
        return used, vel, poses, anchored, increment_pose7(anchor_pose, traj.at(anchor_phase), traj.at(phase))
