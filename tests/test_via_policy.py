"""Via-points the kernel cannot meet are refused (or merged on request); every accepted via-point is met to 1e-9."""

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import GaussianMovementPrimitive, PosePrimitive
from drake_lfd.pathwise import VIA_TOLERANCE, UnmetViaPoints
from drake_lfd.se3 import rotation_angle_between


@pytest.fixture(scope="module")
def mp():
    t = np.linspace(0, 2, 120)
    return GaussianMovementPrimitive.fit(t, np.stack([np.sin(2 * t) + 0.3 * t, np.cos(1.5 * t) * t], 1), seed=0)


@pytest.fixture(scope="module")
def pp():
    t = np.linspace(0, 2, 80)
    pos = np.stack([0.4 + 0.2 * t, 0.1 * np.sin(2 * t), 0.8 + 0.05 * t ** 2], 1)
    quat = Rotation.from_rotvec(np.stack([0.2 * t, 0.1 * np.sin(t), 0.4 * t], 1)).as_quat()
    return PosePrimitive.fit(t, np.concatenate([pos, quat], 1), seed=0)


@st.composite
def via_sets(draw, n_max=6):
    n = draw(st.integers(1, n_max))
    times = draw(st.lists(st.floats(0.0, 2.0), min_size=n, max_size=n))
    if n >= 2 and draw(st.booleans()):
        # A pair closer than the kernel separates, or just beyond: the cases that used to be missed silently.
        times[1] = min(2.0, times[0] + 10 ** draw(st.floats(-12, -1)))
    offsets = draw(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), min_size=n, max_size=n))
    return np.array(times), np.array(offsets)


def _relative_miss(x, y, h):
    scale = np.maximum(1.0, np.maximum(np.abs(y).max(axis=0), np.abs(y - h).max(axis=0)))
    return float((np.abs(x - y).max(axis=0) / scale).max())


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(via_sets())
def test_every_accepted_via_point_is_met_and_the_rest_refused(mp, case):
    times, offsets = case
    try:
        ad = mp.adapter(times, times)
    except UnmetViaPoints as e:
        assert "merge=True" in str(e)
        return
    h = ad.prior_mean
    try:
        x = ad.condition(h + offsets)
    except DrakeLfdError as e:
        assert "same time" in str(e)  # one time, two values: refused too
        return
    assert np.all(np.isfinite(x))
    assert _relative_miss(x, h + offsets, h) <= VIA_TOLERANCE


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(via_sets())
def test_merge_true_always_accepts_and_meets_the_unmerged(mp, case):
    times, offsets = case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ad = mp.adapter(times, times, merge=True)
    h = ad.prior_mean
    try:
        x = ad.condition(h + offsets)
    except DrakeLfdError as e:
        assert "same time" in str(e)
        return
    assert np.all(np.isfinite(x))
    keep = np.ones(times.size, bool)
    for group in ad.merged:
        keep &= ~np.isin(times, group)
    if keep.any():
        assert _relative_miss(x[keep], (h + offsets)[keep], h[keep]) <= VIA_TOLERANCE


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(via_sets(n_max=4), st.integers(0, 2**31))
def test_every_accepted_via_pose_is_met(pp, case, seed):
    times, offsets = case
    rng = np.random.default_rng(seed)
    try:
        ad = pp.adapter(times, times)
    except UnmetViaPoints:
        return
    mean = pp.to_pose7(ad._ad.prior_mean)
    pos = mean[:, :3] + 0.3 * np.c_[offsets, offsets[:, :1]]
    quat = (Rotation.from_rotvec(rng.normal(size=(times.size, 3)) * 0.6) * Rotation.from_quat(mean[:, 3:])).as_quat()
    try:
        x = ad.condition(np.concatenate([pos, quat], 1))
    except DrakeLfdError as e:
        assert "same time" in str(e)
        return
    assert _relative_miss(x[:, :3], pos, mean[:, :3]) <= VIA_TOLERANCE
    assert rotation_angle_between(x[:, 3:], quat).max() <= VIA_TOLERANCE


def test_the_threshold_is_stated_where_the_caller_reads_it(mp):
    from drake_lfd.pathwise import PathwiseAdapter

    assert "1e-9" in PathwiseAdapter.__doc__ and "merge" in PathwiseAdapter.__doc__
    assert "merge=True" in type(mp).adapter.__doc__
