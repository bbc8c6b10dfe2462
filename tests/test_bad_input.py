"""Every bad input named in the GP issue raises DrakeLfdError with a useful message, and builds nothing."""

import warnings

import numpy as np
import pytest

from drake_lfd.demos import load_demo, resample
from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import GaussianMovementPrimitive, PosePrimitive
from drake_lfd.pathwise import UnmetViaPoints
from drake_lfd.se3 import as_unit_quaternions

T = np.linspace(0, 1, 30)
Y = np.stack([np.sin(3 * T), T], axis=1)


@pytest.mark.parametrize("t,demos,match", [
    (T, np.where(np.arange(30)[:, None] == 4, np.nan, Y), r"demos\[0\]: NaN or inf at sample 4"),
    (T, np.where(np.arange(30)[:, None] == 7, np.inf, Y), r"NaN or inf at sample 7"),
    (T[:1], Y[:1], r"at least 2 samples"),
    (np.r_[T[:5], T[4], T[6:]], Y, r"duplicate stamp at index 5"),
    (np.r_[T[:5], T[3], T[6:]], Y, r"decreasing stamp at index 5"),
    ([T, T], [Y, Y[:, :1]], r"different dimensions"),
    (T, Y.T, r"ambiguous"),
    (T, Y[:20], r"20 samples but 30 time stamps"),
])
def test_fit_refuses(t, demos, match):
    with pytest.raises(DrakeLfdError, match=match):
        GaussianMovementPrimitive.fit(t, demos)


def test_error_type_is_a_value_error():
    assert issubclass(DrakeLfdError, ValueError)


@pytest.fixture(scope="module")
def mp():
    return GaussianMovementPrimitive.fit(T, Y, seed=0)


def test_via_time_outside_the_span(mp):
    with pytest.raises(DrakeLfdError, match=r"via_times: time 1.5 is outside .*\[0, 1\]"):
        mp.adapter(T, [0.2, 1.5])
    with pytest.raises(DrakeLfdError, match=r"velocity_times: time -0.1"):
        mp.adapter(T, [0.2], velocity_times=[-0.1])


def test_same_time_different_values(mp):
    with pytest.raises(DrakeLfdError, match=r"two via-points at the same time 0.5 have different values"):
        mp.adapter(T, [0.5, 0.5]).condition(np.array([[0.0, 0.0], [1.0, 0.0]]))
    # Same time, same value is fine and met.
    out = mp.adapter(np.array([0.5]), [0.5, 0.5]).condition(np.array([[0.3, 0.1], [0.3, 0.1]]))
    np.testing.assert_allclose(out, [[0.3, 0.1]], atol=1e-9)


def test_wrong_value_shape_and_nan(mp):
    ad = mp.adapter(T, [0.2, 0.8])
    with pytest.raises(DrakeLfdError, match=r"via_values: expected shape \(2, 2\).*got \(2, 3\)"):
        ad.condition(np.zeros((2, 3)))
    with pytest.raises(DrakeLfdError, match=r"via_values: expected shape \(2, 2\).*got \(2,\)"):
        ad.condition(np.zeros(2))
    with pytest.raises(DrakeLfdError, match=r"via_values: NaN at row 1, column 0"):
        ad.condition(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(DrakeLfdError, match=r"via_mask: expected a boolean array"):
        mp.adapter(T, [0.2], via_mask=np.ones((1, 3), bool))


def test_unknown_kernel():
    with pytest.raises(DrakeLfdError, match=r"kernel: 'rbf' is not one of"):
        GaussianMovementPrimitive.fit(T, Y, kernel="rbf")


def test_quaternions_zero_refused_near_unit_normalized_far_refused():
    with pytest.raises(DrakeLfdError, match=r"zero quaternion at index \[1\]"):
        as_unit_quaternions(np.array([[0, 0, 0, 1.0], [0, 0, 0, 0]]))
    with pytest.warns(UserWarning, match="normalized"):
        q = as_unit_quaternions(np.array([[0, 0, 0, 1.01]]))
    np.testing.assert_allclose(q, [[0, 0, 0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        as_unit_quaternions(np.array([[0, 0, 0, 1.0 + 1e-9]]))  # rounding: silent
    with pytest.raises(DrakeLfdError, match=r"far from 1"):
        as_unit_quaternions(np.array([[0, 0, 0, 2.0]]))


def test_pose_primitive_refuses_bad_poses():
    t = np.linspace(0, 1, 20)
    poses = np.tile([0.1, 0.2, 0.3, 0, 0, 0, 1.0], (20, 1))
    poses[:, 0] += t
    bad = poses.copy()
    bad[3, 3:] = 0.0
    with pytest.raises(DrakeLfdError, match=r"zero quaternion"):
        PosePrimitive.fit(t, bad)
    with pytest.raises(DrakeLfdError, match=r"expected shape \(N, 7\)"):
        PosePrimitive.fit(t, poses[:, :6])
    pp = PosePrimitive.fit(t, poses, seed=0)
    ad = pp.adapter(t, [0.5])
    with pytest.raises(DrakeLfdError, match=r"via_poses quaternions: zero quaternion"):
        ad.condition(np.array([[0, 0, 0, 0, 0, 0, 0.0]]))
    with pytest.raises(DrakeLfdError, match=r"via_poses: contains NaN"):
        ad.condition(np.array([[np.nan, 0, 0, 0, 0, 0, 1.0]]))


def test_loader_errors_name_the_file(tmp_path):
    with pytest.raises(DrakeLfdError, match=r"does not exist"):
        load_demo(tmp_path / "missing.csv")
    p = tmp_path / "bad.csv"
    p.write_text("x,y,z,qx,qy,qz,time\n0,0,0,0,0,0,0\n")
    with pytest.raises(DrakeLfdError, match=r"lacks columns \['qw'\]"):
        load_demo(p)
    p.write_text("x,y,z,qx,qy,qz,qw,time\n0,0,0,0,0,0,1,0\n0,0,0,0,0,0,1,0\n")
    with pytest.raises(DrakeLfdError, match=r"duplicate stamp"):
        load_demo(p)
    with pytest.raises(DrakeLfdError, match=r"unsupported demonstration format '.txt'"):
        load_demo(tmp_path / "a.txt") if (tmp_path / "a.txt").write_text("") is not None else None
    with pytest.raises(DrakeLfdError, match=r"outside"):
        resample(T, Y, np.linspace(0, 2, 5))


def test_close_via_points_are_refused_unless_merged(mp):
    ell = mp.hyperparameters.length_scale.min()
    times = [0.5, 0.5 + 1e-9 * ell, 0.5 + 2e-9 * ell]
    with pytest.raises(UnmetViaPoints, match=r"closer than the kernel can separate.*merge=True"):
        mp.adapter(T, times)
    with pytest.warns(UserWarning, match="merged"):
        ad = mp.adapter(T, times, merge=True)
    assert len(ad.merged) == 1 and ad.merged[0].size == 3
    out = ad.condition(np.array([[0.1, 0.2], [0.1, 0.2], [0.1, 0.2]]))
    assert np.all(np.isfinite(out))


def test_two_via_points_1e4_s_apart_with_different_values_are_an_error(mp):
    # The case: averaged with a warning before, neither met.
    with pytest.raises(DrakeLfdError, match=r"cannot|closer than"):
        mp.adapter(T, [0.5, 0.5 + 1e-4]).condition(np.array([[0.0, 0.0], [1.0, 0.0]]))
