"""Robust Cholesky factorization with escalating jitter."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from drake_lfd.errors import DrakeLfdError

#: relative jitters tried in turn (times the mean diagonal)
JITTERS = (0.0, 1e-12, 1e-11, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3)


def robust_cholesky(K: np.ndarray, what: str = "covariance", where=None) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of K + eps I, eps escalated until it succeeds.

    ``where`` (bool, (n,)) restricts the jitter to some diagonal entries --
    the noisy demonstration rows -- so that exact (zero-noise) via-point rows
    stay exact.

    Returns
    -------
    L : ndarray
        Lower-triangular factor.
    eps : float
        The absolute jitter that was added (0.0 when none was needed).
    """
    K = np.asarray(K, dtype=float)
    if not np.all(np.isfinite(K)):
        raise DrakeLfdError(f"{what}: matrix has NaN or inf entries")
    scale = float(np.mean(np.diag(K))) if K.size else 1.0
    if scale <= 0:
        scale = 1.0
    eye = np.eye(K.shape[0]) if where is None else np.diag(np.asarray(where, float))
    for rel in JITTERS:
        eps = rel * scale
        try:
            L = scipy.linalg.cholesky(K + eps * eye, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            continue
        if np.all(np.isfinite(L)):
            return L, eps
    raise DrakeLfdError(f"{what}: not positive definite even with jitter {JITTERS[-1]:g} x its mean diagonal")


def batched_cholesky(K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cholesky of a batch (B, n, n), jitter escalated per batch member.

    Returns
    -------
    L : ndarray (B, n, n)
    ok : ndarray of bool (B,)
        False where no jitter in :data:`JITTERS` made the member factorable
        (its L is then filled with NaN so callers score it as infinitely bad).
    """
    B, n, _ = K.shape
    if B:
        # Most batches factor without jitter: try the batch as it is first (no copy of K).
        try:
            L = np.linalg.cholesky(K)
            ok = np.all(np.isfinite(L), axis=(1, 2))
            if ok.all():
                return L, ok
        except np.linalg.LinAlgError:
            pass
    L = np.full_like(K, np.nan)
    ok = np.zeros(B, bool)
    scale = np.einsum("bii->b", K) / n
    scale = np.where(scale > 0, scale, 1.0)
    todo = np.arange(B)
    eye = np.eye(n)
    for rel in JITTERS:
        if todo.size == 0:
            break
        Kj = K[todo] + (rel * scale[todo])[:, None, None] * eye
        try:
            Lj = np.linalg.cholesky(Kj)
            good = np.all(np.isfinite(Lj), axis=(1, 2))
        except np.linalg.LinAlgError:
            # numpy fails the whole batch if one member fails: fall back one by one.
            Lj = np.full_like(Kj, np.nan)
            good = np.zeros(todo.size, bool)
            for k in range(todo.size):
                try:
                    Lj[k] = np.linalg.cholesky(Kj[k])
                    good[k] = True
                except np.linalg.LinAlgError:
                    pass
        L[todo[good]] = Lj[good]
        ok[todo[good]] = True
        todo = todo[~good]
    return L, ok
