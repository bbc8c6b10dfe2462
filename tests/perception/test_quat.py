"""The tick's quaternion helpers agree with drake_lfd.se3 (they only drop np.cross' overhead)."""

import numpy as np

from drake_lfd.perception import quat
from drake_lfd.se3 import compose_pose7, exp_map, log_map, quat_multiply


def _poses(rng, n):
    q = rng.normal(size=(n, 4))
    return np.concatenate([rng.normal(size=(n, 3)), q / np.linalg.norm(q, axis=1, keepdims=True)], axis=1)


def test_products_compose_and_maps_match_se3():
    rng = np.random.default_rng(0)
    a, b = _poses(rng, 20), _poses(rng, 20)
    assert np.abs(quat.qmul(a[:, 3:], b[:, 3:]) - quat_multiply(a[:, 3:], b[:, 3:])).max() < 1e-14
    assert np.abs(quat.compose(a, b) - compose_pose7(a, b)).max() < 1e-12
    for k in range(5):
        v = quat.relative_rotvec(b[:, 3:], a[k, 3:])
        assert np.abs(v - log_map(b[:, 3:], a[k, 3:])).max() < 1e-12
        assert np.abs(quat.from_rotvec(v, a[k, 3:]) - exp_map(v, a[k, 3:])).max() < 1e-12


def test_slerp_ends_and_middle():
    rng = np.random.default_rng(1)
    qa, qb = _poses(rng, 6)[:, 3:], _poses(rng, 6)[:, 3:]
    sign = np.sign(np.sum(qa * qb, axis=1, keepdims=True))
    assert np.abs(quat.slerp(qa, qb, np.zeros(6)) - qa).max() < 1e-12
    assert np.abs(quat.slerp(qa, qb, np.ones(6)) - sign * qb).max() < 1e-12
    mid = quat.slerp(qa, qb, np.full(6, 0.5))
    d1 = np.abs(np.sum(mid * qa, axis=1))
    d2 = np.abs(np.sum(mid * qb, axis=1))
    assert np.allclose(d1, d2, atol=1e-12)
