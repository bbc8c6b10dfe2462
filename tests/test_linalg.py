"""Robust Cholesky: exact where it can be, jitter only where allowed, clear errors otherwise."""

import numpy as np
import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.linalg import JITTERS, batched_cholesky, robust_cholesky


def _spd(n, seed=0):
    A = np.random.default_rng(seed).standard_normal((n, n))
    return A @ A.T + n * np.eye(n)


def test_positive_definite_needs_no_jitter():
    K = _spd(6)
    L, eps = robust_cholesky(K)
    assert eps == 0.0
    assert np.allclose(L, np.tril(L))
    np.testing.assert_allclose(L @ L.T, K, rtol=1e-12, atol=1e-12)


def test_singular_matrix_gets_the_smallest_working_jitter():
    v = np.arange(1.0, 5.0)
    K = np.outer(v, v)  # rank one: not factorable without jitter
    L, eps = robust_cholesky(K)
    scale = np.mean(np.diag(K))
    assert eps > 0
    assert eps / scale in JITTERS
    np.testing.assert_allclose(L @ L.T, K + eps * np.eye(4), rtol=1e-10, atol=1e-10)
    # no smaller jitter of the ladder would have worked
    smaller = [r for r in JITTERS if r * scale < eps]
    for r in smaller:
        with pytest.raises(np.linalg.LinAlgError):
            np.linalg.cholesky(K + r * scale * np.eye(4))


def test_jitter_only_on_the_rows_it_is_allowed():
    v = np.array([1.0, 2.0, 3.0])
    K = np.outer(v, v)
    K[0, 0] += 1.0  # row 0 is an exact (zero-noise) via-point row: it must keep its diagonal
    where = np.array([False, True, True])
    L, eps = robust_cholesky(K, where=where)
    recon = L @ L.T
    assert eps > 0
    assert recon[0, 0] == pytest.approx(K[0, 0], rel=1e-12)
    np.testing.assert_allclose(np.diag(recon)[1:], np.diag(K)[1:] + eps, rtol=1e-10)


def test_non_finite_and_indefinite_matrices_are_refused_by_name():
    K = _spd(3)
    K[1, 2] = np.nan
    with pytest.raises(DrakeLfdError, match="kernel"):
        robust_cholesky(K, what="kernel")
    with pytest.raises(DrakeLfdError, match="not positive definite"):
        robust_cholesky(-np.eye(3) * 1e6 - np.ones((3, 3)), what="prior")


def test_batched_matches_one_by_one_and_flags_failures():
    good = np.stack([_spd(5, seed) for seed in range(3)])
    bad = -np.eye(5)[None] * 10.0
    K = np.concatenate([good[:1], bad, good[1:]])
    L, ok = batched_cholesky(K)
    assert ok.tolist() == [True, False, True, True]
    assert np.all(np.isnan(L[1]))
    for b in (0, 2, 3):
        np.testing.assert_allclose(L[b], np.linalg.cholesky(K[b]), rtol=1e-12, atol=1e-12)
