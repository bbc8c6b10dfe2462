"""Stationary base kernels with the derivatives needed for velocity via-points.

A GP ``f`` with covariance ``k(t, s) = kb(t - s)`` has a derivative process
``f'`` whose covariances are derivatives of ``kb`` (Rasmussen & Williams 2006,
sec. 9.4).  Writing ``r = t - s``::

    cov(f(t),  f(s))  =  kb(r)
    cov(f'(t), f(s))  =  kb'(r)          (d r / d t = +1)
    cov(f(t),  f'(s)) = -kb'(r)          (d r / d s = -1)
    cov(f'(t), f'(s)) = -kb''(r)

Both kernels here are twice differentiable at r = 0 (Matern 5/2 is the least
smooth Matern with a mean-square derivative), so velocity observations are
well defined.  Every function is vectorized over a leading batch of length
scales: ``ell`` may be a scalar or broadcast against ``r``.
"""

from __future__ import annotations

import numpy as np

from drake_lfd.errors import DrakeLfdError

KERNEL_NAMES = ("matern52", "se")
_SQRT5 = np.sqrt(5.0)


def base_kernel(name: str, r: np.ndarray, ell, order: int = 0) -> np.ndarray:
    """Evaluate the unit-variance base kernel or its derivative in ``r``.

    Parameters
    ----------
    name : {"matern52", "se"}
        Squared exponential or Matern 5/2.
    r : ndarray
        Time differences ``t - s`` (any shape).
    ell : float or ndarray
        Length-scale(s), broadcast against ``r``.
    order : {0, 1, 2}
        0 for ``kb(r)``, 1 for ``d kb / d r``, 2 for ``d^2 kb / d r^2``.
    """
    r = np.asarray(r, dtype=float)
    ell = np.asarray(ell, dtype=float)
    if name == "se":
        e = np.exp(-0.5 * (r / ell) ** 2)
        if order == 0:
            return e
        if order == 1:
            return -(r / ell**2) * e
        if order == 2:
            return (r**2 / ell**4 - 1.0 / ell**2) * e
    elif name == "matern52":
        u = _SQRT5 * np.abs(r) / ell
        e = np.exp(-u)
        if order == 0:
            return (1.0 + u + u**2 / 3.0) * e
        if order == 1:
            return -(5.0 * r / (3.0 * ell**2)) * (1.0 + u) * e
        if order == 2:
            return -(5.0 / (3.0 * ell**2)) * (1.0 + u - u**2) * e
    else:
        raise DrakeLfdError(f"kernel: unknown kernel {name!r}; expected one of {KERNEL_NAMES}")
    raise DrakeLfdError(f"order: expected 0, 1 or 2, got {order!r}")


def typed_cov(name, ell, t, t_order, s, s_order, amp_t, damp_t, amp_s, damp_s):
    """Cross-covariance between (possibly differentiated) points of a modulated GP.

    The process is ``f(t) = a(t) g(t)`` with ``g`` stationary (unit variance,
    kernel ``kb``) and ``a`` a smooth positive amplitude, i.e. the Hadamard
    product ``K = (a a^T) o Kb`` of paper eq. 3.  Points carry an order: 0 for a
    value, 1 for a time derivative.

    Parameters
    ----------
    name : str
        Base kernel name.
    ell : float or ndarray
        Length-scale; an array of shape ``(B, 1, 1)`` evaluates a batch.
    t, s : ndarray, shape (n,), (m,)
        Times of the two point sets.
    t_order, s_order : ndarray of {0, 1}, shape (n,), (m,)
        Derivative order of each point.
    amp_t, damp_t, amp_s, damp_s : ndarray
        ``a`` and ``a'`` evaluated at ``t`` and ``s``: shapes (n,) and (m,), or
        (B, n) and (B, m) for a batch of amplitudes (one per length-scale).

    Returns
    -------
    ndarray, shape (..., n, m)
    """
    r = t[:, None] - s[None, :]
    ot = np.asarray(t_order)[:, None]
    os_ = np.asarray(s_order)[None, :]
    at, dat = amp_t[..., :, None], damp_t[..., :, None]
    as_, das = amp_s[..., None, :], damp_s[..., None, :]
    t_val, s_val = not np.any(ot), not np.any(os_)
    if t_val and s_val:
        return (at * as_) * base_kernel(name, r, ell, 0)
    # Only the blocks some pair of orders needs (value rows against value and velocity columns need
    # no second derivative), each from the same elementwise products as the full set.
    k0, k1, k2 = kernel_and_derivatives(name, r, ell, second=not (t_val or s_val))
    c00 = at * as_ * k0
    if t_val:
        return np.where(os_ == 0, c00, at * das * k0 - at * as_ * k1)
    c10 = dat * as_ * k0 + at * as_ * k1
    if s_val:
        return np.where(ot == 0, c00, c10)
    # Product rule on a(t) a(s) kb(t - s) for each combination of orders.
    c01 = at * das * k0 - at * as_ * k1
    c11 = dat * das * k0 - dat * as_ * k1 + at * das * k1 - at * as_ * k2
    return np.where(ot == 0, np.where(os_ == 0, c00, c01), np.where(os_ == 0, c10, c11))


def kernel_and_derivatives(name, r, ell, second: bool = True):
    """``kb(r)``, ``kb'(r)`` and (if ``second``, else None) ``kb''(r)``: :func:`base_kernel`'s values, one exp."""
    r = np.asarray(r, dtype=float)
    ell = np.asarray(ell, dtype=float)
    if name == "se":
        e = np.exp(-0.5 * (r / ell) ** 2)
        k1 = -(r / ell**2) * e
        return e, k1, (r**2 / ell**4 - 1.0 / ell**2) * e if second else None
    if name == "matern52":
        u = _SQRT5 * np.abs(r) / ell
        e = np.exp(-u)
        k0 = (1.0 + u + u**2 / 3.0) * e
        k1 = -(5.0 * r / (3.0 * ell**2)) * (1.0 + u) * e
        return k0, k1, -(5.0 / (3.0 * ell**2)) * (1.0 + u - u**2) * e if second else None
    raise DrakeLfdError(f"kernel: unknown kernel {name!r}; expected one of {KERNEL_NAMES}")
