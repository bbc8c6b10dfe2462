"""The replay's tube mesh: a closed ring of the given radius around every path point."""

import numpy as np
import pytest

pytest.importorskip("pydrake")

from drake_lfd.systems.replay import tube_mesh  # noqa: E402


@pytest.mark.parametrize("direction", [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.3, -0.4, 0.866]])
def test_tube_rings_lie_at_the_radius_and_perpendicular_to_the_path(direction):
    d = np.asarray(direction) / np.linalg.norm(direction)
    P = np.outer(np.linspace(0.0, 1.0, 12), d) + [0.1, 0.2, 0.3]
    radii = np.linspace(0.01, 0.05, 12)
    V, F = tube_mesh(P, radii, sides=8)
    assert V.shape == (3, 12 * 8) and F.shape == (3, 2 * 11 * 8)
    ring = V.T.reshape(12, 8, 3) - P[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(ring, axis=2), radii[:, None] * np.ones((1, 8)), rtol=1e-12)
    np.testing.assert_allclose(ring @ d, 0.0, atol=1e-12)
    assert F.min() == 0 and F.max() == V.shape[1] - 1
    # every quad of the side wall is two triangles: each vertex is used by six triangles inside the tube
    counts = np.bincount(F.ravel(), minlength=V.shape[1]).reshape(12, 8)
    assert np.all(counts[1:-1] == 6)


def test_tube_of_a_curved_path_has_no_nan():
    s = np.linspace(0, np.pi, 40)
    P = np.stack([np.cos(s), np.sin(s), 0.2 * s], axis=1)
    V, F = tube_mesh(P, 0.02)
    assert np.all(np.isfinite(V))


def test_a_checked_path_is_drawn_by_its_clearance_with_the_repair_via_points():
    from drake_lfd.systems.meshcat_replay import make_meshcat
    from drake_lfd.systems.replay import TrajectoryDrawer
    from drake_lfd.trajectory import PoseTrajectory

    meshcat = make_meshcat()
    drawer = TrajectoryDrawer(meshcat)
    t = np.linspace(0.0, 1.0, 30)
    poses = np.zeros((30, 7))
    poses[:, 0], poses[:, 6] = t, 1.0
    # Unchecked, penetrating, below the margin, near it, clear: one tube per run of samples.
    c = np.r_[np.full(5, np.inf), np.full(5, -0.01), np.full(5, 0.004), np.full(5, 0.02), np.full(10, 0.1)]
    traj = PoseTrajectory(t, poses, 3, meta={"clearance": c, "clearance_margin_m": 0.008,
                                             "repair_positions": np.array([[0.3, 0.0, 0.1]]),
                                             "repair_keep_positions": np.zeros((0, 3))})
    drawer._draw_clearance("/lfd/test", traj)
    for name, start in (("penetrating", 5), ("below_margin", 10), ("near", 15), ("clear", 20)):
        assert meshcat.HasPath(f"/lfd/test/clearance/{name}_{start}")
    assert not meshcat.HasPath("/lfd/test/clearance/clear_0")     # the unchecked samples are not coloured
    assert meshcat.HasPath("/lfd/test/repair_vias/via_0")
