"""Trust-region-reflective least squares with bounds: SciPy 1.17.1's ``least_squares(method="trf",
tr_solver="exact")`` step for step, its per-iteration arithmetic compiled (numba).

Written by hand because SciPy's per-iteration Python overhead dominated these small problems (15-300 residuals, 7-14
parameters: 0.3-0.8 ms per iteration around residuals and a Jacobian that cost 30-60 us). The functions below mirror
``trf_bounds``, ``select_step`` and the helpers of ``scipy.optimize._lsq.common`` in the same operation order with the
same BLAS and LAPACK calls (``dot``, ``gemv``, ``gesdd``), NumPy's pairwise summation and libm's ``pow`` where NumPy
calls it, so that the iterates agree with SciPy's to the last bit (``tests/test_lidar_trust_region.py``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numba
import numpy as np

__all__ = ["least_squares_trf"]

EPS = np.finfo(float).eps

# NumPy computes ``scalar ** 0.5``, ``scalar ** 2`` and ``array ** 3`` with libm's pow, which rounds differently from
# sqrt and x * x about once in a thousand; LLVM rewrites pow with a constant 0.5 or 2.0 into those, so the exponents
# reach the compiled code as data: 0.5, 2.0, 3.0, -0.5, -1.5.
_EXPONENTS = np.array([0.5, 2.0, 3.0, -0.5, -1.5])

_jit = numba.njit(cache=True, error_model="numpy")
_inline = numba.njit(cache=True, error_model="numpy", inline="always")   # the small helpers: 6 s less compiling


@_inline
def _norm(a):
    """``numpy.linalg.norm(a)`` of a vector: the square root of a BLAS dot."""
    return np.sqrt(np.dot(a, a))


@_inline
def _pymax(a, b):
    """Python's ``max(a, b)``: ``a`` unless ``b`` is larger."""
    return b if b > a else a


@_jit
def _block_sum(a, start, n):
    """NumPy's sum of a block of at most 128 numbers: in order below 8, else eight interleaved accumulators."""
    if n < 8:
        res = 0.0
        for i in range(start, start + n):
            res += a[i]
        return res
    r = a[start:start + 8].copy()
    i = 8
    while i < n - n % 8:
        for j in range(8):
            r[j] += a[start + i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[start + i]
        i += 1
    return res


@_jit
def _pairwise_sum(a):
    """``numpy.sum(a)``: NumPy's pairwise summation, halving (in multiples of 8) down to blocks of 128.

    Written as a loop over an explicit stack: numba's cache mishandles recursive functions (segfaults on reload).
    """
    n = a.size
    if n <= 128:
        return _block_sum(a, 0, n)
    starts = np.empty(128, dtype=np.int64)
    sizes = np.empty(128, dtype=np.int64)
    stages = np.empty(128, dtype=np.int64)
    sums = np.empty(128)
    starts[0], sizes[0], stages[0] = 0, n, 0
    top, done = 1, 0
    while top > 0:
        start, size = starts[top - 1], sizes[top - 1]
        if size <= 128:
            sums[done] = _block_sum(a, start, size)
            done += 1
            top -= 1
            continue
        half = size // 2
        half -= half % 8
        stage = stages[top - 1]
        stages[top - 1] = stage + 1
        if stage == 0:
            starts[top], sizes[top], stages[top] = start, half, 0
            top += 1
        elif stage == 1:
            starts[top], sizes[top], stages[top] = start + half, size - half, 0
            top += 1
        else:
            sums[done - 2] += sums[done - 1]
            done -= 1
            top -= 1
    return sums[0]


@_jit
def _strictly_feasible(x, lb, ub, rstep):
    """SciPy's ``make_strictly_feasible`` (``find_active_constraints`` with ``rtol=rstep``)."""
    x_new = x.copy()
    for i in range(x.size):
        active = 0
        if rstep == 0:
            if x[i] <= lb[i]:
                active = -1
            if x[i] >= ub[i]:
                active = 1
        else:
            lower_dist, upper_dist = x[i] - lb[i], ub[i] - x[i]
            lower_threshold = rstep * max(1.0, abs(lb[i]))
            upper_threshold = rstep * max(1.0, abs(ub[i]))
            if np.isfinite(lb[i]) and lower_dist <= min(upper_dist, lower_threshold):
                active = -1
            if np.isfinite(ub[i]) and upper_dist <= min(lower_dist, upper_threshold):
                active = 1
        if active == -1:
            x_new[i] = np.nextafter(lb[i], ub[i]) if rstep == 0 else lb[i] + rstep * max(1.0, abs(lb[i]))
        elif active == 1:
            x_new[i] = np.nextafter(ub[i], lb[i]) if rstep == 0 else ub[i] - rstep * max(1.0, abs(ub[i]))
        if x_new[i] < lb[i] or x_new[i] > ub[i]:
            x_new[i] = 0.5 * (lb[i] + ub[i])
    return x_new


@_inline
def _step_size_to_bound(x, s, lb, ub):
    """SciPy's ``step_size_to_bound``: the step along ``s`` to the first bound and which bounds it hits (-1, 0, 1)."""
    n = x.size
    steps = np.full(n, np.inf)
    for i in range(n):
        if s[i] != 0:
            lo, hi = (lb[i] - x[i]) / s[i], (ub[i] - x[i]) / s[i]
            steps[i] = hi if hi > lo or np.isnan(hi) else lo
    min_step = np.min(steps)
    hits = np.zeros(n, dtype=np.int64)
    for i in range(n):
        if steps[i] == min_step:
            hits[i] = int(np.sign(s[i]))
    return min_step, hits


@_inline
def _intersect_trust_region(x, s, Delta, ex):
    """SciPy's ``intersect_trust_region``: the negative and positive ``t`` with ``||x + s t|| = Delta``."""
    a = np.dot(s, s)
    if a == 0:
        raise ValueError("`s` is zero.")
    b = np.dot(x, s)
    c = np.dot(x, x) - Delta ** ex[1]
    if c > 0:
        raise ValueError("`x` is not within the trust region.")
    d = np.sqrt(b * b - a * c)
    q = -(b + math.copysign(d, b))
    t1, t2 = q / a, c / q
    return (t1, t2) if t1 < t2 else (t2, t1)


@_inline
def _quadratic_1d(J, g, s, diag):
    """SciPy's ``build_quadratic_1d`` without ``s0``: ``a, b`` of the model along ``s``."""
    v = np.dot(J, s)
    a = np.dot(v, v)
    a += np.dot(s * diag, s)
    a *= 0.5
    b = np.dot(g, s)
    return a, b, v


@_inline
def _quadratic_1d_from(J, g, s, diag, s0):
    """SciPy's ``build_quadratic_1d`` with ``s0``: ``a, b, c`` of the model along ``s0 + s t``."""
    a, b, v = _quadratic_1d(J, g, s, diag)
    u = np.dot(J, s0)
    b += np.dot(u, v)
    c = 0.5 * np.dot(u, u) + np.dot(g, s0)
    b += np.dot(s0 * diag, s)
    c += 0.5 * np.dot(s0 * diag, s0)
    return a, b, c


@_inline
def _minimize_quadratic_1d(a, b, lb, ub, c):
    """SciPy's ``minimize_quadratic_1d``: the minimum ``(t, y)`` of ``a t^2 + b t + c`` on ``[lb, ub]``."""
    t = np.empty(3)
    t[0], t[1] = lb, ub
    k = 2
    if a != 0:
        extremum = -0.5 * b / a
        if lb < extremum < ub:
            t[2] = extremum
            k = 3
    best, y_best = 0, np.nan
    for i in range(k):                               # np.argmin: the first minimum, or the first NaN
        y = t[i] * (a * t[i] + b) + c
        if np.isnan(y):
            return t[i], y
        if i == 0 or y < y_best:
            best, y_best = i, y
    return t[best], y_best


@_inline
def _evaluate_quadratic(J, g, s, diag):
    """SciPy's ``evaluate_quadratic`` for one step: ``0.5 s^T (J^T J + diag) s + g^T s``."""
    Js = np.dot(J, s)
    q = np.dot(Js, Js)
    q += np.dot(s * diag, s)
    return 0.5 * q + np.dot(s, g)


@_inline
def _phi_and_derivative(alpha, suf, s, Delta, ex):
    """The root function of SciPy's ``solve_lsq_trust_region`` and its derivative."""
    denom = s * s + alpha
    p_norm = _norm(suf / denom)
    phi = p_norm - Delta
    phi_prime = -_pairwise_sum(suf * suf / denom ** ex[2]) / p_norm
    return phi, phi_prime


@_jit
def _solve_lsq_trust_region(n, m, uf, s, V, Delta, initial_alpha, ex):
    """SciPy's ``solve_lsq_trust_region`` (More's method on one SVD, ``rtol=0.01``, ``max_iter=10``)."""
    suf = s * uf
    full_rank = False
    if m >= n:
        threshold = EPS * m * s[0]
        full_rank = s[-1] > threshold
    if full_rank:
        p = -np.dot(V, uf / s)
        if _norm(p) <= Delta:
            return p, 0.0
    alpha_upper = _norm(suf) / Delta
    alpha_lower = 0.0
    if full_rank:
        phi, phi_prime = _phi_and_derivative(0.0, suf, s, Delta, ex)
        alpha_lower = -phi / phi_prime
    if not full_rank and initial_alpha == 0:
        alpha = _pymax(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** ex[0])
    else:
        alpha = initial_alpha
    for _ in range(10):
        if alpha < alpha_lower or alpha > alpha_upper:
            alpha = _pymax(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** ex[0])
        phi, phi_prime = _phi_and_derivative(alpha, suf, s, Delta, ex)
        if phi < 0:
            alpha_upper = alpha
        ratio = phi / phi_prime
        alpha_lower = _pymax(alpha_lower, alpha - ratio)
        alpha -= (phi + Delta) * ratio / Delta
        if np.abs(phi) < 0.01 * Delta:
            break
    p = -np.dot(V, suf / (s * s + alpha))
    p *= Delta / _norm(p)
    return p, alpha


@_inline
def _in_bounds(x, lb, ub):
    for i in range(x.size):
        if not (x[i] >= lb[i] and x[i] <= ub[i]):
            return False
    return True


@_jit
def _select_step(x, J_h, diag_h, g_h, p, p_h, d, Delta, lb, ub, theta, ex):
    """SciPy's ``select_step``: the best of the trust-region step, its reflection and the Cauchy step."""
    if _in_bounds(x + p, lb, ub):
        p_value = _evaluate_quadratic(J_h, g_h, p_h, diag_h)
        return p, p_h, -p_value

    p_stride, hits = _step_size_to_bound(x, p, lb, ub)
    r_h = p_h.copy()
    for i in range(r_h.size):
        if hits[i] != 0:
            r_h[i] *= -1
    r = d * r_h

    p *= p_stride
    p_h *= p_stride
    x_on_bound = x + p

    to_tr = _intersect_trust_region(p_h, r_h, Delta, ex)[1]
    to_bound = _step_size_to_bound(x_on_bound, r, lb, ub)[0]

    r_stride = to_tr if to_tr < to_bound else to_bound
    if r_stride > 0:
        r_stride_l = (1 - theta) * p_stride / r_stride
        r_stride_u = theta * to_bound if r_stride == to_bound else to_tr
    else:
        r_stride_l, r_stride_u = 0.0, -1.0

    if r_stride_l <= r_stride_u:
        a, b, c = _quadratic_1d_from(J_h, g_h, r_h, diag_h, p_h)
        r_stride, r_value = _minimize_quadratic_1d(a, b, r_stride_l, r_stride_u, c)
        r_h *= r_stride
        r_h += p_h
        r = r_h * d
    else:
        r_value = np.inf

    p *= theta
    p_h *= theta
    p_value = _evaluate_quadratic(J_h, g_h, p_h, diag_h)

    ag_h = -g_h
    ag = d * ag_h
    to_tr = Delta / _norm(ag_h)
    to_bound = _step_size_to_bound(x, ag, lb, ub)[0]
    ag_stride = theta * to_bound if to_bound < to_tr else to_tr
    a, b, _ = _quadratic_1d(J_h, g_h, ag_h, diag_h)
    ag_stride, ag_value = _minimize_quadratic_1d(a, b, 0.0, ag_stride, 0.0)
    ag_h *= ag_stride
    ag *= ag_stride

    if p_value < r_value and p_value < ag_value:
        return p, p_h, -p_value
    if r_value < p_value and r_value < ag_value:
        return r, r_h, -r_value
    return ag, ag_h, -ag_value


@_jit
def _model(J, fortran, f, x, lb, ub, scale, scale_inv, robust, f_scale, fs2, need_model, gtol, ex):
    """The linearisation at ``x`` (the top of ``trf_bounds``' loop): loss scaling, gradient, Coleman-Li scaling and
    the SVD of the augmented Jacobian.

    ``J`` (C-contiguous) and ``f`` are the raw Jacobian and residuals, ``fortran`` whether the caller's Jacobian was
    Fortran-ordered (NumPy's gradient then runs another BLAS kernel), ``fs2`` is ``f_scale ** 2`` as Python computes
    it. Returns ``cost`` (as ``trf_bounds`` computes it before its loop), ``g_norm``, the first radius, ``theta``,
    ``d``, ``diag_h``, ``g_h``, ``J_h``, ``uf``, ``s`` and ``V``; the arrays are empty if ``g_norm < gtol`` or not
    ``need_model``.
    """
    m, n = J.shape
    if robust:
        rho0 = np.empty(m)
        rho1 = np.empty(m)
        rho2 = np.empty(m)
        for i in range(m):
            q = f[i] / f_scale
            t = 1 + q * q
            rho0[i] = 2 * (np.sqrt(t) - 1) * fs2
            rho1[i] = t ** ex[3]
            rho2[i] = -0.5 * t ** ex[4] / fs2
        cost = 0.5 * _pairwise_sum(rho0)
        J_scale = rho1 + 2 * rho2 * (f * f)
        for i in range(m):
            if J_scale[i] < EPS:
                J_scale[i] = EPS
        J_scale = np.sqrt(J_scale)
        f = f * (rho1 / J_scale)
        J_scaled = np.empty((m, n))
        for i in range(m):
            for j in range(n):
                J_scaled[i, j] = J[i, j] * J_scale[i]
        J = J_scaled
    else:
        cost = 0.5 * np.dot(f, f)
    g = np.dot(np.ascontiguousarray(J.T), f) if fortran else np.dot(J.T, f)

    v = np.ones(n)
    dv = np.zeros(n)
    for i in range(n):
        if g[i] < 0 and np.isfinite(ub[i]):
            v[i], dv[i] = ub[i] - x[i], -1.0
        if g[i] > 0 and np.isfinite(lb[i]):
            v[i], dv[i] = x[i] - lb[i], 1.0
    g_norm = np.max(np.abs(g * v))
    for i in range(n):
        if dv[i] != 0:
            v[i] *= scale_inv[i]
    delta0 = _norm(x * scale_inv / np.sqrt(v))
    theta = _pymax(0.995, 1 - g_norm)
    if not need_model or g_norm < gtol:
        e1, e2 = np.empty(0), np.empty((0, 0))
        return cost, g_norm, delta0, theta, e1, e1, e1, e2, e1, e1, e2

    d = np.sqrt(v) * scale
    diag_h = g * dv * scale
    g_h = d * g
    J_h = np.empty((m, n))
    J_augmented = np.zeros((m + n, n))
    f_augmented = np.zeros(m + n)
    for i in range(m):
        for j in range(n):
            J_h[i, j] = J[i, j] * d[j]
            J_augmented[i, j] = J_h[i, j]
        f_augmented[i] = f[i]
    for i in range(n):
        J_augmented[m + i, i] = np.sqrt(diag_h[i])
    U, s, Vt = np.linalg.svd(J_augmented, full_matrices=False)
    uf = np.dot(U.T, f_augmented)
    return cost, g_norm, delta0, theta, d, diag_h, g_h, J_h, uf, s, Vt.T


@_jit
def _trial_step(x, lb, ub, J_h, g_h, diag_h, d, uf, s, V, Delta, alpha, theta, ex):
    """One trial of ``trf_bounds``' inner loop up to the residual call: the trust-region solution, the selected step
    and the strictly feasible new point. Returns ``x_new, step, step_h, predicted_reduction, alpha``."""
    m, n = J_h.shape
    p_h, alpha = _solve_lsq_trust_region(n, m, uf, s, V, Delta, alpha, ex)
    p = d * p_h
    step, step_h, predicted_reduction = _select_step(x, J_h, diag_h, g_h, p, p_h, d, Delta, lb, ub, theta, ex)
    x_new = _strictly_feasible(x + step, lb, ub, 0.0)
    return x_new, step, step_h, predicted_reduction, alpha


@_jit
def _assess(f_new, x, step, step_h, cost, Delta, alpha, predicted_reduction, robust, f_scale, fs2, ftol, xtol):
    """The rest of the inner loop: cost, radius update and termination test. Returns ``finite, cost_new,
    actual_reduction, Delta, alpha, status`` (status 0: go on)."""
    step_h_norm = _norm(step_h)
    for i in range(f_new.size):
        if not np.isfinite(f_new[i]):
            return False, np.nan, np.nan, 0.25 * step_h_norm, alpha, 0
    if robust:
        rho0 = np.empty(f_new.size)
        for i in range(f_new.size):
            q = f_new[i] / f_scale
            rho0[i] = 2 * (np.sqrt(1 + q * q) - 1)
        cost_new = 0.5 * fs2 * _pairwise_sum(rho0)
    else:
        cost_new = 0.5 * np.dot(f_new, f_new)
    actual_reduction = cost - cost_new

    # update_tr_radius
    if predicted_reduction > 0:
        ratio = actual_reduction / predicted_reduction
    elif predicted_reduction == 0 and actual_reduction == 0:
        ratio = 1.0
    else:
        ratio = 0.0
    Delta_new = Delta
    if ratio < 0.25:
        Delta_new = 0.25 * step_h_norm
    elif ratio > 0.75 and step_h_norm > 0.95 * Delta:
        Delta_new *= 2.0

    # check_termination
    ftol_satisfied = actual_reduction < ftol * cost and ratio > 0.25
    xtol_satisfied = _norm(step) < xtol * (xtol + _norm(x))
    status = 4 if ftol_satisfied and xtol_satisfied else 2 if ftol_satisfied else 3 if xtol_satisfied else 0
    if status == 0:
        alpha *= Delta / Delta_new
        Delta = Delta_new
    return True, cost_new, actual_reduction, Delta, alpha, status


def _tolerance(tol: float | None, name: str) -> float:
    if tol is None:
        return 0.0
    if tol < EPS:
        warnings.warn(f"Setting `{name}` below the machine epsilon ({EPS:.2e}) effectively disables the "
                      "corresponding termination condition.", stacklevel=3)
    return tol


def _residuals(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """``fun(x)`` as a float64 copy (SciPy's VectorFunction copies it too)."""
    return np.array(np.atleast_1d(fun(x.copy())), dtype=float)


def _jacobian(jac: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> tuple[np.ndarray, bool]:
    """``jac(x)`` C-contiguous and whether SciPy's copy of it (``astype``, order ``K``) is Fortran-ordered."""
    J = np.atleast_2d(np.asarray(jac(x.copy()), dtype=float))
    if not (J.flags.c_contiguous or J.flags.f_contiguous):
        J = J.astype(float, order="K")
    fortran = J.flags.f_contiguous and not J.flags.c_contiguous
    return np.ascontiguousarray(J), fortran


def least_squares_trf(fun: Callable[[np.ndarray], np.ndarray], jac: Callable[[np.ndarray], np.ndarray],
                      x0, lower, upper, x_scale, max_nfev: int | None, loss: str = "linear", f_scale: float = 1.0,
                      ftol: float | None = 1e-8, xtol: float | None = 1e-8,
                      gtol: float | None = 1e-8) -> tuple[np.ndarray, int]:
    """``scipy.optimize.least_squares(fun, x0, jac=jac, bounds=(lower, upper), method="trf", x_scale=x_scale,
    max_nfev=max_nfev, loss=loss, f_scale=f_scale, ftol=ftol, xtol=xtol, gtol=gtol)`` with a dense Jacobian
    (``tr_solver="exact"``): returns ``(x, nfev)``, the same numbers as SciPy's ``res.x`` and ``res.nfev``.

    ``loss`` is ``"linear"`` or ``"soft_l1"``; ``x_scale`` positive (array or scalar); at least one bound must be
    finite (SciPy runs another algorithm, ``trf_no_bounds``, without any). The residuals and the Jacobian are used as
    float64. Unlike SciPy, ``jac`` is not called once more after the last accepted step (its result would only feed
    the returned ``jac``, ``grad`` and ``status``); ``fun`` and ``jac`` get copies of x, as in SciPy.
    """
    if loss not in ("linear", "soft_l1"):
        raise ValueError("`loss` must be 'linear' or 'soft_l1'.")
    if max_nfev is not None and max_nfev <= 0:
        raise ValueError("`max_nfev` must be None or positive integer.")
    if np.iscomplexobj(x0):
        raise ValueError("`x0` must be real.")
    x0 = np.atleast_1d(x0).astype(float)
    if x0.ndim > 1:
        raise ValueError("`x0` must have at most 1 dimension.")
    n = x0.size
    lb, ub = (np.ascontiguousarray(np.resize(b, n) if np.ndim(b) == 0 else b, dtype=float) for b in (lower, upper))
    if lb.shape != x0.shape or ub.shape != x0.shape:
        raise ValueError("Inconsistent shapes between bounds and `x0`.")
    if np.any(lb >= ub):
        raise ValueError("Each lower bound must be strictly less than each upper bound.")
    if not np.all((x0 >= lb) & (x0 <= ub)):
        raise ValueError("Initial guess is outside of provided bounds")
    if np.all(lb == -np.inf) and np.all(ub == np.inf):
        raise ValueError("least_squares_trf needs a finite bound (SciPy uses trf_no_bounds without any).")
    scale = np.asarray(1.0 if x_scale is None else x_scale, dtype=float)
    if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
        raise ValueError("`x_scale` must be array_like with positive numbers.")
    scale = np.ascontiguousarray(np.resize(scale, n) if scale.ndim == 0 else scale)
    if scale.shape != x0.shape:
        raise ValueError("Inconsistent shapes between `x_scale` and `x0`.")
    ftol, xtol, gtol = _tolerance(ftol, "ftol"), _tolerance(xtol, "xtol"), _tolerance(gtol, "gtol")
    if ftol < EPS and xtol < EPS and gtol < EPS:
        raise ValueError(f"At least one of the tolerances must be higher than machine epsilon ({EPS:.2e}).")

    x = _strictly_feasible(x0, lb, ub, 1e-10)
    f = _residuals(fun, x)
    if f.ndim != 1:
        raise ValueError(f"`fun` must return at most 1-d array_like. f0.shape: {f.shape}")
    if not np.all(np.isfinite(f)):
        raise ValueError("Residuals are not finite in the initial point.")
    m = f.size
    J, fortran = _jacobian(jac, x)
    if J.shape != (m, n):
        raise ValueError(f"The return value of `jac` has wrong shape: expected {(m, n)}, actual {J.shape}.")
    if max_nfev is None:
        max_nfev = 100 * n
    robust = loss == "soft_l1"
    f_scale = float(f_scale)
    fs2 = f_scale ** 2                                  # Python's pow, as in SciPy's loss function
    scale_inv = 1 / scale
    nfev = 1

    cost, g_norm, Delta, theta, d, diag_h, g_h, J_h, uf, s, V = _model(
        J, fortran, f, x, lb, ub, scale, scale_inv, robust, f_scale, fs2, nfev < max_nfev, gtol, _EXPONENTS)
    if Delta == 0:
        Delta = 1.0
    alpha = 0.0
    while not g_norm < gtol and nfev < max_nfev:
        actual_reduction, status = -1.0, 0
        while actual_reduction <= 0 and nfev < max_nfev:
            x_new, step, step_h, predicted, alpha = _trial_step(x, lb, ub, J_h, g_h, diag_h, d, uf, s, V, Delta,
                                                                alpha, theta, _EXPONENTS)
            f_new = _residuals(fun, x_new)
            nfev += 1
            finite, cost_new, reduction, Delta, alpha, status = _assess(
                f_new, x, step, step_h, cost, Delta, alpha, predicted, robust, f_scale, fs2, ftol, xtol)
            if not finite:
                continue
            actual_reduction = reduction
            if status:
                break
        if actual_reduction <= 0:                       # rejected: SciPy's next check stops (status or max_nfev)
            break
        x, cost = x_new, cost_new
        if status or nfev == max_nfev:                  # SciPy evaluates jac once more here and then stops
            break
        J, fortran = _jacobian(jac, x)
        _, g_norm, _, theta, d, diag_h, g_h, J_h, uf, s, V = _model(
            J, fortran, f_new, x, lb, ub, scale, scale_inv, robust, f_scale, fs2, nfev < max_nfev, gtol, _EXPONENTS)
    return x, nfev
