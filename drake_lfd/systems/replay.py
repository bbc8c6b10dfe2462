"""Drawing the LfD trajectories into Meshcat, live and into its recording.

Meshcat draws lines one pixel wide in most WebGL implementations, so
trajectories are drawn as triangle-mesh tubes: thin ones for the paths, and a
translucent one whose radius is twice the GP's standard deviation for the
uncertainty tube.  When a trajectory is re-adapted (a goal changed), the new
one is added under a new path and the recording switches visibility at that
instant, so the HTML replay shows the switch when it happened.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from drake_lfd.systems.lfd import TICK_HZ, ViaPoses
from drake_lfd.trajectory import PoseTrajectory

COLORS = {
    "leader_nominal": Rgba(0.55, 0.55, 0.55, 1.0),
    "follower_nominal": Rgba(0.55, 0.55, 0.55, 1.0),
    "leader": Rgba(0.90, 0.10, 0.10, 1.0),     # red
    "follower": Rgba(0.10, 0.35, 0.95, 1.0),   # blue
    "leader_tube": Rgba(0.95, 0.45, 0.10, 0.25),
    "follower_tube": Rgba(0.10, 0.75, 0.95, 0.25),
    "leader_via": Rgba(0.95, 0.85, 0.05, 1.0),  # yellow
    "follower_via": Rgba(0.10, 0.85, 0.25, 1.0),  # green
    "repair_via": Rgba(0.85, 0.10, 0.85, 1.0),  # magenta: via-points the clearance repair pushed out
    "repair_keep": Rgba(0.55, 0.25, 0.85, 1.0),  # violet: via-points it added to hold the plan elsewhere
}
#: The colours of the clearance along a checked path: penetrating (< 0), below the margin, within 2 cm
#: above it, clear.
CLEARANCE_BINS = (("penetrating", Rgba(0.85, 0.0, 0.0, 0.9)), ("below_margin", Rgba(1.0, 0.55, 0.0, 0.9)),
                  ("near", Rgba(0.95, 0.9, 0.1, 0.9)), ("clear", Rgba(0.1, 0.75, 0.2, 0.9)))


def tube_mesh(points, radii, sides: int = 8):
    """Vertices (3, N*sides) and triangles (3, 2*(N-1)*sides) of a tube around a polyline."""
    P = np.asarray(points, float)
    n_pts = P.shape[0]
    r = np.broadcast_to(np.asarray(radii, float), (n_pts,))
    tang = np.gradient(P, axis=0)
    norm = np.linalg.norm(tang, axis=1, keepdims=True)
    tang = np.divide(tang, norm, out=np.tile([1.0, 0, 0], (n_pts, 1)), where=norm > 1e-12)
    # A ring frame from the tangent and a fixed reference axis (z, or x where the
    # path runs vertically): enough for a display tube with eight sides.
    ref = np.where(np.abs(tang[:, 2:3]) > 0.9, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    normals = np.cross(tang, ref)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    binormals = np.cross(tang, normals)
    ang = 2 * np.pi * np.arange(sides) / sides
    ring = np.cos(ang)[None, :, None] * normals[:, None, :] + np.sin(ang)[None, :, None] * binormals[:, None, :]
    V = (P[:, None, :] + r[:, None, None] * ring).reshape(-1, 3)
    i = np.arange(n_pts - 1)[:, None] * sides
    k = np.arange(sides)[None, :]
    a, b = i + k, i + (k + 1) % sides
    c, d = a + sides, b + sides
    faces = np.stack([np.stack([a, c, b], -1), np.stack([b, c, d], -1)], axis=2).reshape(-1, 3)
    return V.T.copy(), faces.T.astype(np.int32).copy()


class TrajectoryDrawer(LeafSystem):
    """Draws nominal and adapted trajectories, their tubes and via-point markers.

    Input ports
    -----------
    leader_nominal, follower_nominal : PoseTrajectory
    leader_trajectory, follower_trajectory : PoseTrajectory
    leader_via_poses, follower_via_poses : ViaPoses

    Args:
        meshcat: the Meshcat instance.
        visualizer: the MeshcatVisualizer whose recording gets the visibility switches (optional).
        prefix: Meshcat path prefix.
    """

    def __init__(self, meshcat, visualizer=None, prefix="/lfd"):
        super().__init__()
        self.meshcat, self.visualizer, self.prefix = meshcat, visualizer, prefix
        empty = PoseTrajectory(np.array([0.0, 1.0]), np.tile([0, 0, 0, 0, 0, 0, 1.0], (2, 1)), -1)
        self._ports = {}
        for name in ("leader_nominal", "follower_nominal", "leader_trajectory", "follower_trajectory"):
            self._ports[name] = self.DeclareAbstractInputPort(name, AbstractValue.Make(empty))
        for name in ("leader_via_poses", "follower_via_poses"):
            self._ports[name] = self.DeclareAbstractInputPort(
                name, AbstractValue.Make(ViaPoses(-1, np.zeros(0), np.zeros((0, 7)))))
        self._shown = {}  # role -> (revision, path) currently visible
        self.switches = []  # (time, role, revision)
        self.DeclarePeriodicPublishEvent(1.0 / TICK_HZ, 0.0, self._publish)
        self.DeclareInitializationPublishEvent(self._publish)
        self._nominal_drawn = False

    def _set_visible(self, path, visible, time):
        self.meshcat.SetProperty(path, "visible", visible)
        if self.visualizer is not None:
            rec = self.visualizer.get_mutable_recording()
            rec.SetProperty(rec.frame(time), path, "visible", visible)

    def _draw_traj(self, path, traj, rgba, radius, tube_rgba=None):
        pts = traj.positions()
        V, F = tube_mesh(pts, radius)
        self.meshcat.SetTriangleMesh(f"{path}/path", V, F, rgba)
        if tube_rgba is not None and traj.variance is not None:
            sd = np.sqrt(np.maximum(traj.variance[:, :3].mean(axis=1), 0.0))
            V, F = tube_mesh(pts, np.clip(2.0 * sd, 0.005, 0.06))
            self.meshcat.SetTriangleMesh(f"{path}/tube", V, F, tube_rgba)

    def _draw_clearance(self, path, traj):
        """The part of the path that was checked, coloured by its clearance (bins of
        :data:`CLEARANCE_BINS`), and the repair's via-points (magenta: pushed out; violet: held)."""
        c = traj.meta.get("clearance")
        if c is None:
            return
        c = np.asarray(c, float)
        margin = float(traj.meta.get("clearance_margin_m", 0.0))
        pts = traj.positions()
        edges = [0.0, margin, margin + 0.02, np.inf]
        label = np.full(c.size, -1)
        for b in range(4):
            lo = -np.inf if b == 0 else edges[b - 1]
            label[np.isfinite(c) & (c >= lo) & (c < edges[b])] = b
        for b, (name, rgba) in enumerate(CLEARANCE_BINS):
            k = 0
            for i in range(1, c.size + 1):
                if i == c.size or label[i] != label[i - 1]:
                    if label[i - 1] == b and i - k >= 2:
                        V, F = tube_mesh(pts[k:i], 0.006)
                        self.meshcat.SetTriangleMesh(f"{path}/clearance/{name}_{k}", V, F, rgba)
                    k = i
        for kind, color in (("repair", "repair_via"), ("repair_keep", "repair_keep")):
            for i, p in enumerate(np.asarray(traj.meta.get(f"{kind}_positions", np.zeros((0, 3))))):
                self.meshcat.SetObject(f"{path}/{kind}_vias/via_{i}", Sphere(0.014), COLORS[color])
                self.meshcat.SetTransform(f"{path}/{kind}_vias/via_{i}", RigidTransform(p))

    def _draw_vias(self, path, via: ViaPoses, rgba):
        for i, p in enumerate(via.poses):
            self.meshcat.SetObject(f"{path}/via_{i}", Sphere(0.016), rgba)
            self.meshcat.SetTransform(f"{path}/via_{i}", RigidTransform(p[:3]))

    def _publish(self, context):
        t = context.get_time()
        if not self._nominal_drawn:
            for role in ("leader", "follower"):
                nom = self._ports[f"{role}_nominal"].Eval(context)
                if nom.revision >= -1 and nom.t.size > 2:
                    self._draw_traj(f"{self.prefix}/{role}/nominal", nom, COLORS[f"{role}_nominal"], 0.003)
            self._nominal_drawn = True
        for role in ("leader", "follower"):
            traj = self._ports[f"{role}_trajectory"].Eval(context)
            if traj.revision < 0 or traj.t.size < 3:
                continue
            shown = self._shown.get(role)
            if shown is not None and shown[0] == traj.revision:
                continue
            path = f"{self.prefix}/{role}/adapted_rev{traj.revision}"
            self._draw_traj(path, traj, COLORS[role], 0.003, COLORS[f"{role}_tube"])
            self._draw_clearance(path, traj)
            via = self._ports[f"{role}_via_poses"].Eval(context)
            self._draw_vias(f"{path}/vias", via, COLORS[f"{role}_via"])
            if self.visualizer is not None:
                # Hidden in the replay until the instant it was adapted.
                rec = self.visualizer.get_mutable_recording()
                rec.SetProperty(0, path, "visible", t <= 0.0)
            self._set_visible(path, True, t)
            if shown is not None:
                self._set_visible(shown[1], False, t)
            self._shown[role] = (traj.revision, path)
            self.switches.append((t, role, traj.revision))
