"""The control tick's trusted fast path is the validating path's arithmetic, bitwise, and refuses nothing it accepts."""

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from drake_lfd.gp import Anchor
from drake_lfd.kernels import KERNEL_NAMES, base_kernel, kernel_and_derivatives, typed_cov
from drake_lfd.poses import PoseAnchor
from drake_lfd.se3 import exp_map, log_map, quat_conjugate, quat_multiply

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                       HealthCheck.function_scoped_fixture])


@st.composite
def pose_case(draw):
    """Via times (sorted, distinct), via-poses near the demo's, an anchor (time, pose, rate or None)."""
    n = draw(st.integers(1, 4))
    times = sorted(draw(st.lists(st.floats(0.0, 3.0), min_size=n, max_size=n, unique=True)))
    if any(b - a < 0.05 for a, b in zip(times[:-1], times[1:])):
        times = list(np.linspace(0.0, 3.0, n))
    seed = draw(st.integers(0, 2**31 - 1))
    ta = draw(st.floats(0.0, 3.0))
    with_rate = draw(st.booleans())
    return np.array(times), seed, ta, with_rate


def _poses(rng, n, pp, times):
    mean = pp.predict(times)[0]
    pos = mean[:, :3] + rng.normal(0.0, 0.05, (n, 3))
    rot = Rotation.from_quat(mean[:, 3:]) * Rotation.from_rotvec(rng.normal(0.0, 0.3, (n, 3)))
    return np.concatenate([pos, rot.as_quat()], axis=1)


@FAST
@given(pose_case())
def test_pose_adapter_fast_path_is_bitwise_the_validating_one(pose_primitive, case):
    _, _, pp = pose_primitive
    times, seed, ta, with_rate = case
    rng = np.random.default_rng(seed)
    pad = pp.adapter(np.linspace(0.0, 3.0, 97), times)
    via = _poses(rng, times.size, pp, times)
    six = pp.to_tangent(via)
    # No anchor.
    assert np.array_equal(pad.condition(via), pad.condition_six_trusted(six))
    assert np.array_equal(pad.condition_six(six), pad.condition_six_trusted(six))
    # An anchor at a run-time instant, with or without a rate.
    pose = _poses(rng, 1, pp, np.array([ta]))[0]
    rate = rng.normal(0.0, 0.2, 6) if with_rate else None
    validating = pad.condition(via, anchor=PoseAnchor(ta, pose, rate))
    a6 = Anchor(ta, pp.to_tangent(pose[None])[0], rate)
    out = np.full((97, 7), np.nan)
    fast = pad.condition_six_trusted(six, a6, out)
    assert fast is out
    assert np.array_equal(validating, fast)
    assert np.array_equal(pad.condition_six(six, a6), fast)
    np.testing.assert_allclose(np.linalg.norm(fast[:, 3:], axis=1), 1.0, atol=1e-12)


@st.composite
def masked_case(draw):
    """A 6-D adapter with masks, merged via times and velocity rows: the general (not simple) gathering."""
    seed = draw(st.integers(0, 2**31 - 1))
    with_vel = draw(st.booleans())
    merged = draw(st.booleans())
    ta = draw(st.one_of(st.floats(0.0, 3.0), st.sampled_from([0.0, 1.0, 3.0, 3.0 + 1e-10])))
    with_rate = draw(st.booleans())
    return seed, with_vel, merged, ta, with_rate


@FAST
@given(masked_case())
def test_general_adapter_fast_path_is_bitwise_the_validating_one(pose_primitive, case):
    _, _, pp = pose_primitive
    seed, with_vel, merged, ta, with_rate = case
    rng = np.random.default_rng(seed)
    gmp = pp.gmp
    vt = np.array([0.0, 1.0, 1.0 + (1e-4 if merged else 0.5), 3.0])
    wt = np.array([2.0]) if with_vel else np.array([])
    mask = rng.random((4, 6)) < 0.7
    mask[0] = True
    mask[-1, -1] = False  # at least one entry outside the mask, or a seed can draw the simple case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the merge warning
        ad = gmp.adapter(np.linspace(0.0, 3.0, 61), vt, velocity_times=wt, via_mask=mask, merge=True)
    values = gmp.predict(vt)[0] + rng.normal(0.0, 0.05, (4, 6))
    if merged:
        values[2] = values[1]              # two via-points at one time must agree
    values = np.where(mask, values, np.nan)  # entries outside the mask are ignored, NaN allowed
    vel = rng.normal(0.0, 0.1, (wt.size, 6)) if with_vel else None
    anchor = Anchor(ta, gmp.predict([min(ta, 3.0)])[0][0] + rng.normal(0.0, 0.01, 6),
                    rng.normal(0.0, 0.1, 6) if with_rate else None)
    assert not ad.simple
    for a in (None, anchor):
        ref = ad.condition(values, vel, a)
        assert np.array_equal(ref, ad.condition_trusted(values, vel, a))
        # Lists and integers are accepted by both.
        assert np.array_equal(ad.condition(values.tolist(), None if vel is None else vel.tolist(), a),
                              ad.condition_trusted(values.tolist(), None if vel is None else vel.tolist(), a))


def test_fast_path_accepts_what_the_validating_path_accepts(pose_primitive):
    """Edge inputs the validating path takes: a time a rounding error past the span, lists, scalars of numpy."""
    _, _, pp = pose_primitive
    via = pp.predict([0.0, 1.5, 3.0])[0]
    six = pp.to_tangent(via)
    t1 = pp.t_span[1]
    for prior in ("additive", "frames"):
        pad = pp.adapter(np.linspace(0.0, 3.0, 50), [0.0, 1.5, 3.0], prior=prior)
        for ta, value, rate in ((t1 + 1e-10, six[2].tolist(), None), (np.float32(0.7), six[1], [0.0] * 6),
                                (np.int64(1), tuple(six[1]), np.zeros(6)), (-1e-12, six[0], None)):
            validating = pad.condition_six(six.tolist(), Anchor(ta, value, rate))
            assert np.array_equal(validating, pad.condition_six_trusted(six.tolist(), Anchor(ta, value, rate)))


def test_anchor_blocks_are_the_primitives_covariances_bitwise(pose_primitive):
    """The fused anchor blocks and the one-time mean reproduce the general functions' numbers exactly."""
    _, _, pp = pose_primitive
    gmp = pp.gmp
    pad = pp.adapter(np.linspace(0.0, 3.0, 120), [0.0, 0.8, 2.1, 3.0])
    ad = pad._ad
    rt, ro = ad._rows[0]
    for ta in (0.0, 0.37, 1.9999, 3.0):
        for k in (1, 2):
            at, ao = np.full(k, ta), np.arange(k)
            amp = gmp._amp(at) if k > 1 else (gmp._amp_values(at), None)
            KqA, KTA, KAA = ad._anchor_blocks(ta, k, amp)
            assert np.array_equal(KqA, gmp._prior_cov_all(ad.t_query, np.zeros(ad.t_query.size, int), at, ao))
            assert np.array_equal(KTA, gmp._prior_cov_all(rt, ro, at, ao))
            assert np.array_equal(KAA, gmp._prior_cov_all(at, ao, at, ao))
            assert np.array_equal(ad._cross_to_anchor(at, ao, amp), KqA)
            assert np.array_equal(gmp._post_mean_at(ta, k, amp), gmp._post_mean_all(at, ao))
            # One kernel row against the grid, the via rows and the training rows: the same numbers again.
            hA, KqA2, KTA2, KAA2 = ad._anchor_row(ta, k)
            assert np.array_equal(hA, gmp._post_mean_all(at, ao))
            for a, b in ((KqA2, KqA), (KTA2, KTA), (KAA2, KAA)):
                assert a.shape == b.shape and np.array_equal(a, b)


@pytest.mark.parametrize("seed", range(4))
def test_spline_rows_are_scipys_bitwise(pose_primitive, seed):
    """The anchor's four spline rows from one knot search are scipy's own evaluation, bitwise, across the span."""
    _, _, pp = pose_primitive
    gmp = pp.gmp
    t0, t1 = gmp.t_span
    rng = np.random.default_rng(seed)
    knots = gmp._mean_spline.x
    for ta in np.concatenate([rng.uniform(t0, t1, 200), knots[rng.integers(0, knots.size, 20)], [t0, t1]]):
        ta = float(ta)
        m0, m1, a0, a1 = gmp._splines_at(ta)
        a, da = gmp._amp(np.full(2, ta))
        assert np.array_equal(m0, gmp._mean_spline(np.array([ta]))[0])
        assert np.array_equal(m1, gmp._mean_spline(np.array([ta]), 1)[0])
        assert np.array_equal(a0, a[0]) and np.array_equal(a1, da[0])


@pytest.mark.parametrize("kernel", KERNEL_NAMES)
def test_typed_cov_blocks_are_the_full_products(kernel):
    """typed_cov computes only the blocks its orders need; each is the full product rule's, bitwise."""
    rng = np.random.default_rng(3)
    t, s = np.sort(rng.random(7)) * 3, np.sort(rng.random(5)) * 3
    ell = np.array([0.4, 1.3])[:, None, None]
    amp = [rng.random((2, n)) + 0.5 for n in (7, 7, 5, 5)]

    def full(ot, os_):
        r = t[:, None] - s[None, :]
        k0, k1, k2 = (base_kernel(kernel, r, ell, o) for o in (0, 1, 2))
        at, dat, as_, das = amp[0][..., :, None], amp[1][..., :, None], amp[2][..., None, :], amp[3][..., None, :]
        c00 = at * as_ * k0
        c10 = dat * as_ * k0 + at * as_ * k1
        c01 = at * das * k0 - at * as_ * k1
        c11 = dat * das * k0 - dat * as_ * k1 + at * das * k1 - at * as_ * k2
        o, p = ot[:, None], os_[None, :]
        return np.where(o == 0, np.where(p == 0, c00, c01), np.where(p == 0, c10, c11))

    for ot, os_ in ((np.zeros(7, int), np.array([0, 1, 0, 1, 1])), (np.array([1, 0, 0, 1, 0, 0, 1]), np.zeros(5, int)),
                    (np.array([1, 0, 0, 1, 0, 0, 1]), np.array([0, 1, 0, 1, 1]))):
        assert np.array_equal(typed_cov(kernel, ell, t, ot, s, os_, *amp), full(ot, os_))
    k = kernel_and_derivatives(kernel, t[:, None] - s[None, :], ell)
    for o in (0, 1, 2):
        assert np.array_equal(k[o], base_kernel(kernel, t[:, None] - s[None, :], ell, o))


def test_tangent_maps_do_not_depend_on_the_batch():
    """A pose's tangent (and back) is the same whichever other poses it is mapped with."""
    q = Rotation.random(50, random_state=1).as_quat()
    ref = Rotation.random(random_state=2).as_quat()
    v = log_map(q, ref)
    assert np.array_equal(v, np.array([log_map(q[i:i + 1], ref)[0] for i in range(50)]))
    e = exp_map(v, ref)
    assert np.array_equal(e, np.array([exp_map(v[i:i + 1], ref)[0] for i in range(50)]))
    # ... and they are the quaternion product they stand for, to rounding.
    np.testing.assert_allclose(log_map(q, np.tile(ref, (50, 1))), v, atol=1e-14)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", e, q)), 1.0, atol=1e-14)
    np.testing.assert_allclose(quat_multiply(quat_conjugate(ref), e), quat_multiply(quat_conjugate(ref), q) *
                               np.sign(np.einsum("ij,ij->i", e, q))[:, None], atol=1e-14)


@FAST
@given(pose_case())
def test_frame_aware_fast_path_is_bitwise_the_validating_one(pose_primitive, case):
    """The leader's path (frame-aware prior): condition_six_trusted is condition_six bitwise, and
    condition on the poses the six rows stand for."""
    _, _, pp = pose_primitive
    times, seed, ta, with_rate = case
    if times.size < 2:
        times = np.array([0.0, 3.0])
    rng = np.random.default_rng(seed)
    pad = pp.adapter(np.linspace(0.0, 3.0, 83), times, prior="frames")
    six = pp.to_tangent(_poses(rng, times.size, pp, times))
    assert np.array_equal(pad.condition(pp.to_pose7(six)), pad.condition_six_trusted(six))
    rate = rng.normal(0.0, 0.2, 6) if with_rate else None
    a6 = Anchor(ta, pp.to_tangent(_poses(rng, 1, pp, np.array([ta])))[0], rate)
    out = np.full((83, 7), np.nan)
    fast = pad.condition_six_trusted(six, a6, out)
    assert fast is out and np.array_equal(pad.condition_six(six, a6), fast)
    np.testing.assert_allclose(np.linalg.norm(fast[:, 3:], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("phase", ["time", "path"])
def test_blend_at_a_few_times_is_the_built_blends_bitwise(pose_primitive, phase):
    """FrameBlend.evaluate_at (the anchor's three times, no blend built) gives the built blend's R, b and q."""
    from drake_lfd.frame_prior import FrameBlend

    _, _, pp = pose_primitive
    rng = np.random.default_rng(7)
    kt = np.array([0.0, 0.9, 2.2, 3.0])
    piv = pp.predict(kt)[0][:, :3]
    path = (np.linspace(0, 3, 64), pp.predict(np.linspace(0, 3, 64))[0][:, :3]) if phase == "path" else None
    blend = FrameBlend(kt, piv, np.linspace(0, 3, 50), path, phase)
    q = Rotation.random(4, random_state=3).as_quat()
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, :3, :3] = Rotation.from_quat(q).as_matrix()
    T[:, :3, 3] = rng.normal(0, 0.1, (4, 3))
    knots = blend.knots(T, q)
    for times in (np.array([0.0]), np.array([1.3, 1.3 - 1e-4, 1.3 + 1e-4]), np.array([3.0, 0.9, 2.2]), rng.uniform(0, 3, 5)):
        ref = FrameBlend(kt, piv, times, path, phase).evaluate(T, q)
        for got in (blend.evaluate_at(times, T, q), blend.evaluate_at(times, T, q, knots)):
            assert np.array_equal(got.R, ref.R) and np.array_equal(got.b, ref.b) and np.array_equal(got.q, ref.q)
    full, lean = blend.evaluate(T, q), blend.evaluate(T, q, rates=False, knots=knots)
    assert lean.Rdot is None and np.array_equal(lean.R, full.R) and np.array_equal(lean.b, full.b)


def test_validating_path_names_each_bad_argument(pose_primitive):
    """One stacked test on the fast path; a failure is worded by argument, and near-unit quaternions still pass."""
    from drake_lfd.errors import DrakeLfdError

    _, _, pp = pose_primitive
    for prior in ("additive", "frames"):
        pad = pp.adapter(np.linspace(0.0, 3.0, 40), [0.0, 1.5, 3.0], prior=prior)
        via = pp.predict([0.0, 1.5, 3.0])[0]
        good = PoseAnchor(1.0, pp.predict([1.0])[0][0], np.zeros(6))
        for bad_via, anchor, match in ((via[:2], None, r"via_poses: expected 3 rows"),
                                       (np.where(np.arange(7) == 1, np.nan, via), None, r"via_poses: contains NaN"),
                                       (via, PoseAnchor(1.0, good.pose, np.full(6, np.inf)), r"anchor.rate"),
                                       (via, PoseAnchor(1.0, np.full(7, np.nan), None), r"anchor.pose: contains NaN"),
                                       (via, PoseAnchor(1.0, good.pose, np.zeros(5)), r"anchor.rate")):
            with pytest.raises(DrakeLfdError, match=match):
                pad.condition(bad_via, anchor=anchor)
        # Quaternions off unit by more than rounding take the worded path: normalized, with a warning.
        off = via.copy()
        off[:, 3:] *= 1.0 + 1e-4
        with pytest.warns(UserWarning, match="via_poses quaternions"):
            got = pad.condition(off, anchor=good)
        np.testing.assert_allclose(got, pad.condition(via, anchor=good), atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_value_and_rate_anchor_update_is_the_general_one(pose_primitive, seed):
    """The goal tick's anchored update (value and rate, its few-call form) is _update -> _anchor_correction's numbers
    to rounding, on random grids, via times, targets, anchor times (at and near a via row too: it defers there) and
    values; and the front door runs it.

    "To rounding" is measured against the problem's own sensitivity: an anchor a few hundredths of a length-scale
    from a via row makes the bordered Schur complement nearly singular, and there the general path itself moves by
    up to 1e-2 when the anchor time moves by one ulp.  The two forms must differ by no more than a small multiple
    of that, and by 1e-9 (relative) where the anchor is a quarter of the longest length-scale or more from every via row."""
    _, _, pp = pose_primitive
    rng = np.random.default_rng(seed)
    ell = float(np.max(pp.gmp.hyperparameters.length_scale))
    for _ in range(8):
        n = int(rng.integers(1, 6))
        vt = np.sort(rng.choice(np.linspace(0.0, 3.0, 31), n, replace=False))
        ad = pp.adapter(np.sort(rng.uniform(0.0, 3.0, int(rng.integers(20, 200)))), vt)._ad
        assert ad._anchor_fixed is not None and pp.gmp.kernel == "matern52"
        M, r = ad._base_rows.shape
        for ta in np.concatenate([rng.uniform(0.0, 3.0, 6), vt[:1], vt[:1] + 1e-7, vt[:1] + 0.3 * ell, [0.0, 3.0]]):
            ta = float(min(ta, 3.0))
            y = ad._base_rows + rng.normal(0.0, 0.1, (M, r))
            values = rng.normal(0.0, 0.3, (M, 2))
            resid = y - ad._base_rows

            def general(ta, values=values):
                return ad._base_q + np.einsum("mqr,mr->qm", ad._G, resid) + ad._anchor_correction(ta, values, resid)
            ref = general(ta)
            fast = ad._update_value_and_rate(y, ta, values)
            near = min(abs(float(t) - ta) for t in ad._row_times) <= ad._merge_tol
            assert (fast is None) == near
            if fast is None:
                assert np.array_equal(ad._update(y, ta, values), ref)
                continue
            assert np.array_equal(ad._update(y, ta, values), fast)
            scale = max(1.0, float(np.abs(ref).max()))
            step = 2.0**-52 * max(1.0, abs(ta))                             # an ulp of the span's times
            sens = max(float(np.abs(general(t2) - ref).max()) for t2 in (max(ta - step, 0.0), min(ta + step, 3.0)))
            sens = max(sens, float(np.abs(general(ta, values * (1.0 + 2.0**-52)) - ref).max()))
            err = float(np.abs(fast - ref).max())
            assert err <= 64.0 * sens + 1e-12 * scale, (ta, err, sens)
            if min(abs(vt - ta)) >= 0.25 * ell:
                assert err <= 1e-9 * scale, (ta, err)


def test_stacked_solve_is_numpys_solve():
    """The anchored update's solve is np.linalg.solve's own gufunc: the same numbers, the same refusal."""
    from drake_lfd.pathwise import _solve_stacked

    rng = np.random.default_rng(5)
    for n in (1, 2, 3):
        A = rng.normal(size=(6, n, n)) + 3.0 * np.eye(n)
        b = rng.normal(size=(6, n, 1))
        assert np.array_equal(_solve_stacked(A, b), np.linalg.solve(A, b))
    with pytest.raises(np.linalg.LinAlgError):
        _solve_stacked(np.zeros((6, 2, 2)), np.ones((6, 2, 1)))
