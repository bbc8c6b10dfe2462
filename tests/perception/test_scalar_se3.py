"""The transport tick's float arithmetic (drake_lfd.perception.scalar_se3) against drake_lfd.se3's numpy one.

On x86-64 with AVX2 (where these were written) every case is equal to the bit;
numpy's kernels may sum 3 or 4 terms in another order on other machines, so
the tests assert agreement to a few ulps, and that most cases agree exactly
(a wrong formula, sign or branch would agree in none).
"""

import numpy as np

from drake_lfd import se3
from drake_lfd.perception import scalar_se3 as ss
from drake_lfd.perception.follower import rate_limit_pose7
from drake_lfd.perception.fusion import _world_turn, velocity_at
from drake_lfd.perception.safety import _angle, _slerp

N = 1000


def _quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _close(a, b, ulps=4):
    a, b = np.asarray(a, float), np.asarray(b, float)
    tol = ulps * np.spacing(np.maximum(np.abs(a), np.abs(b))) + 1e-300
    return bool(np.all(np.abs(a - b) <= tol))


def _check(pairs):
    """Every pair within a few ulps, and (a wrong formula agrees in none) most of them to the bit."""
    assert all(_close(a, b) for a, b in pairs)
    assert np.mean([np.array_equal(np.asarray(a, float), np.asarray(b, float)) for a, b in pairs]) > 0.5


def test_products_and_rotations_match_se3():
    rng = np.random.default_rng(0)
    qa, qb, v = _quats(rng, N), _quats(rng, N), rng.normal(size=(N, 3))
    _check([(ss.quat_multiply(a, b), se3.quat_multiply(a, b)) for a, b in zip(qa, qb)])
    _check([(ss.quat_rotate(a, x), se3.quat_rotate(a, x)) for a, x in zip(qa, v)])
    _check([(ss.norm3(x), np.linalg.norm(x)) for x in v])
    _check([(ss.unit4(2.0 * a), np.asarray(2.0 * a) / np.linalg.norm(2.0 * a)) for a in qa])
    pa = np.concatenate([v, qa], axis=1)
    pb = np.concatenate([rng.normal(size=(N, 3)), qb], axis=1)
    _check([(ss.compose_pose7(a, b), se3.compose_pose7(a, b, validate=False)) for a, b in zip(pa, pb)])


def test_log_and_exp_maps_match_se3_at_every_scale():
    rng = np.random.default_rng(1)
    ref = _quats(rng, N)
    scale = rng.choice([1e-10, 1e-7, 1e-3, 0.5, 3.0], size=N)
    v = rng.normal(size=(N, 3))
    v *= (scale / np.linalg.norm(v, axis=1))[:, None]
    _check([(ss.exp_map(x, r), se3.exp_map(x, r)) for x, r in zip(v, ref)])
    _check([(ss.exp_map_rows(x, r), se3.exp_map(x[None], r[None])[0]) for x, r in zip(v, ref)])
    q = np.array([se3.exp_map(x, r) for x, r in zip(v, ref)])  # near the reference too (the small branch)
    q[::3] *= -1.0  # the other sign of the same rotation
    _check([(ss.log_map(a, r), se3.log_map(a, r)) for a, r in zip(q, ref)])
    _check([(ss.log_map_rows(a, r), se3.log_map(a[None], r[None])[0]) for a, r in zip(q, ref)])
    _check([(ss.rotvec_of(a), se3.log_map(a, [0.0, 0.0, 0.0, 1.0])) for a in q])


def test_the_tick_functions_built_on_them_match_the_numpy_formulas():
    rng = np.random.default_rng(2)
    qa, qb = _quats(rng, N), _quats(rng, N)
    f = rng.uniform(0.0, 1.0, size=N)
    _check([(_slerp(a[None], b[None], [t])[0], se3.slerp(a[None], b[None], np.array([t]))[0])
            for a, b, t in zip(qa, qb, f)])
    _check([(_angle(a[None], b[None])[0], 2.0 * np.arccos(np.clip(np.abs(a @ b), 0.0, 1.0))) for a, b in zip(qa, qb)])
    w = rng.normal(size=(N, 3)) * 0.05
    _check([(_world_turn(x, q), se3.quat_multiply(se3.exp_map(x, [0, 0, 0, 1.0]), q)
             / np.linalg.norm(se3.quat_multiply(se3.exp_map(x, [0, 0, 0, 1.0]), q))) for x, q in zip(w, qa)])
    box = np.concatenate([rng.normal(size=(N, 3)), qa], axis=1)
    tw = rng.normal(size=(N, 6))
    pt = np.concatenate([rng.normal(size=(N, 3)), qb], axis=1)
    _check([(velocity_at(b, t, p), np.r_[t[:3] + np.cross(t[3:], p[:3] - b[:3]), t[3:]]) for b, t, p in zip(box, tw, pt)])


def test_rate_limit_matches_the_numpy_formula_and_cuts_back_only_beyond_the_limits():
    rng = np.random.default_rng(3)
    for _ in range(500):
        prev = np.r_[rng.normal(size=3), _quats(rng, 1)[0]]
        step = np.r_[rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.02]
        cmd = np.r_[prev[:3] + step[:3], se3.exp_map(step[3:], prev[3:])]
        out, lim = rate_limit_pose7(prev, cmd, 0.01, 0.02)
        dp = np.linalg.norm(cmd[:3] - prev[:3])
        da = np.linalg.norm(se3.log_map(cmd[3:], prev[3:]))
        assert lim == (dp > 0.01 * (1 + 1e-9) or da > 0.02 * (1 + 1e-9))
        if not lim:
            assert out is cmd
        else:
            assert np.linalg.norm(out[:3] - prev[:3]) <= 0.01 * (1 + 1e-9)
            assert np.linalg.norm(se3.log_map(out[3:], prev[3:])) <= 0.02 * (1 + 1e-9)


def test_the_commands_increment_matches_the_numpy_formula():
    from drake_lfd.perception.follower import increment_pose7

    rng = np.random.default_rng(4)
    pairs = []
    for _ in range(N):
        c, a, b = (np.r_[rng.normal(size=3), q] for q in _quats(rng, 3))
        q = se3.quat_multiply(se3.quat_multiply(b[3:], se3.quat_conjugate(a[3:])), c[3:])
        pairs.append((increment_pose7(c, a, b), np.concatenate([c[:3] + (b[:3] - a[:3]), q / np.linalg.norm(q)])))
    _check(pairs)
