import math

import numpy as np
import pytest

from drake_lfd.compare import Frame2D
from drake_lfd.compare.frames import demo_frames, product_of_gaussians
from drake_lfd.compare.metrics import (
    adaptation_metrics,
    chord_cosines,
    dtw_distance,
    endpoint_distance,
    goal_cosine,
    shape_error,
    start_cosine,
)
from drake_lfd.errors import DrakeLfdError


def test_frame_round_trip_and_rotation():
    f = Frame2D(1.0, -2.0, 0.7)
    pts = np.array([[0.3, 0.4], [-1.0, 2.0]])
    np.testing.assert_allclose(f.to_world(f.to_local(pts)), pts, atol=1e-12)
    np.testing.assert_allclose(f.to_world([1.0, 0.0]), f.origin + f.heading, atol=1e-12)
    np.testing.assert_allclose(f.rotation @ f.rotation.T, np.eye(2), atol=1e-12)


@pytest.mark.parametrize("bad", [(math.nan, 0, 0), (0, math.inf, 0), (0, 0, math.nan), ("a", 0, 0)])
def test_frame_rejects_non_finite(bad):
    with pytest.raises(DrakeLfdError):
        Frame2D(*bad)


def test_demo_frames_use_k_sample_heading():
    demo = np.column_stack([np.arange(10.0), np.zeros(10)])
    demo[-1] = [8.0, 1.0]  # last segment turns up: goal heading from q_N - q_{N-5}
    start, goal = demo_frames(demo, k=5)
    assert start.theta == 0.0 and (start.x, start.y) == (0.0, 0.0)
    assert goal.theta == pytest.approx(math.atan2(1.0, 4.0))


def test_metrics_hand_computed():
    # xi: 0 -> (1, 1) in 5 equal steps, then straight up for 5 steps.
    xi = np.vstack([np.linspace([0, 0], [1, 1], 6), [[1, 1 + i] for i in range(1, 6)]])
    start = Frame2D(0.0, 0.0, 0.0)  # heading +x; xi leaves along 45 deg
    goal = Frame2D(1.0, 7.0, math.pi / 2)  # heading +y; xi ends at (1, 6)
    assert start_cosine(xi, start, k=5) == pytest.approx(math.sqrt(0.5))
    assert goal_cosine(xi, goal, k=5) == pytest.approx(1.0)
    assert endpoint_distance(xi, start, goal) == pytest.approx(1.0)
    m = adaptation_metrics(xi + [3.0, 4.0], start, goal, k=5)
    assert m["D"] == pytest.approx(5.0 + math.hypot(3.0, 3.0))
    reverse = Frame2D(0.0, 0.0, math.pi + math.pi / 4)
    assert start_cosine(xi, reverse, k=5) == pytest.approx(-1.0)


def test_dtw_distance_known_values():
    a = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert dtw_distance(a, a) == 0.0
    # Repeating a sample costs nothing under warping.
    b = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert dtw_distance(a, b) == 0.0
    # A shift by 1 in y: every aligned pair costs 1; path of 3 steps, / (3 + 3).
    assert dtw_distance(a, a + [0.0, 1.0]) == pytest.approx(3.0 / 6.0)


def test_product_of_gaussians_scalar_case():
    means = np.array([[0.0, 0.0], [2.0, 4.0]])
    covs = np.array([np.eye(2), 3.0 * np.eye(2)])
    mean, cov = product_of_gaussians(means, covs)
    np.testing.assert_allclose(cov, 0.75 * np.eye(2), atol=1e-9)
    np.testing.assert_allclose(mean, [0.5, 1.0], atol=1e-9)


def test_chord_cosines_hand_computed():
    # Demo: 30 samples along +x for 10 samples, then turning up (+y).
    demo = np.vstack([[[i, 0.0] for i in range(11)], [[10.0, i] for i in range(1, 20)]])
    frames = demo_frames(demo, k=5)
    assert frames[0].theta == 0.0 and frames[1].theta == pytest.approx(math.pi / 2)
    # The demo itself, in its own frames: every chord is its own reference.
    for k in (1, 5, 10, 20):
        cs, cg = chord_cosines(demo, demo, frames, frames, k)
        assert cs == pytest.approx(1.0) and cg == pytest.approx(1.0)
    # A trajectory that leaves straight along +x: at k = 20 the turned demo chord
    # q_20 - q_0 = (10, 10) is at 45 deg to it.
    straight = np.column_stack([np.arange(30.0), np.zeros(30)])
    cs, _ = chord_cosines(straight, demo, frames, frames, 20)
    assert cs == pytest.approx(math.sqrt(0.5))
    # Turning the start frame by 90 deg turns the reference: the demo rotated by
    # 90 deg about its start scores 1, the unrotated one 0 (k = 5: along +x vs +y).
    new = (frames[0].moved(0.0, 0.0, math.pi / 2), frames[1])
    rot = demo @ np.array([[0.0, 1.0], [-1.0, 0.0]])
    assert chord_cosines(rot, demo, frames, new, 5)[0] == pytest.approx(1.0)
    assert chord_cosines(demo, demo, frames, new, 5)[0] == pytest.approx(0.0, abs=1e-12)
    # At k = 5 the chord reference is the frame's heading: the same as eq. 11.
    xi = demo + np.random.default_rng(0).normal(scale=0.05, size=demo.shape)
    assert chord_cosines(xi, demo, frames, new, 5)[0] == pytest.approx(start_cosine(xi, new[0], 5))
    with pytest.raises(DrakeLfdError, match="k must be"):
        chord_cosines(xi, demo, frames, new, 30)


def test_shape_error_hand_computed():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    # Invariant to rotation, uniform scale and translation of the adapted trajectory.
    a = 0.9
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    assert shape_error(2.5 * square @ rot.T + [3.0, -1.0], square) == pytest.approx(0.0, abs=1e-12)
    # A reflection is not a similarity: the mirrored L-shape keeps an error.
    ell = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]])
    assert shape_error(ell * [1.0, -1.0], ell) > 0.1
    # Best alignment of a rectangle 2 x 1 onto the unit square, by hand: centred
    # corners (+-1, +-0.5) onto (+-0.5, +-0.5); the optimal scale is
    # sum <a_i, b_i> / sum |a_i|^2 = (4 * 0.75) / (4 * 1.25) = 0.6, leaving
    # residuals (+-0.1, -+0.2) at every corner: RMS sqrt(0.01 + 0.04) = sqrt(0.05).
    rect = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    assert shape_error(rect, square) == pytest.approx(math.sqrt(0.05))


def test_adaptation_metrics_with_demo_has_every_column():
    demo = np.column_stack([np.linspace(0, 1, 40), np.sin(np.linspace(0, 2, 40))])
    frames = demo_frames(demo)
    m = adaptation_metrics(demo, *frames, demo=demo, demo_frames=frames)
    assert set(m) == {"cos_s", "cos_g", "D", "cos_s_10", "cos_g_10", "cos_s_20", "cos_g_20", "cos_s_5",
                      "cos_g_5", "shape_err"}
    assert m["shape_err"] == pytest.approx(0.0, abs=1e-12) and m["cos_s_20"] == pytest.approx(1.0)
