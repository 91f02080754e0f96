"""The compiled trust-region-reflective solver against SciPy's ``least_squares(method="trf")``: the same x and nfev
on bounded curve fits, a solution on its bounds, free and half-bounded parameters with extreme ``x_scale``, the
soft-L1 loss with outliers, an exhausted ``max_nfev`` and degenerate problems."""

import numpy as np
import pytest
import scipy.optimize._lsq.trf as scipy_trf
from scipy.optimize import least_squares

from sitepose.lidar.trust_region import least_squares_trf


def _exp_fit(seed, m, k, outliers=0, units=None):
    """Residuals and Jacobian of ``sum_j a_j exp(-b_j t) + c`` (``n = 2k + 1``) on noisy seeded data; ``units``
    multiplies the true parameters (the solver sees ``x = p * units``)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 4, m)[:, None]
    units = np.ones(2 * k + 1) if units is None else units

    def model(x):
        p = x / units
        return np.exp(-t * p[k:2 * k]) @ p[:k] + p[-1]

    def jac(x):
        p = x / units
        e = np.exp(-t * p[k:2 * k])
        return np.hstack([e, -e * p[:k] * t, np.ones((m, 1))]) / units

    p_true = np.r_[rng.uniform(0.5, 2, k), np.sort(rng.uniform(0.3, 4, k)), 0.3]
    y = model(p_true * units) + 0.01 * rng.standard_normal(m)
    if outliers:
        y[rng.choice(m, outliers, replace=False)] += rng.uniform(1, 3, outliers)
    return (lambda x: model(x) - y), jac, rng


def _compare(fun, jac, x0, lo, hi, x_scale, max_nfev, loss="linear", f_scale=1.0):
    res = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale=x_scale, max_nfev=max_nfev,
                        loss=loss, f_scale=f_scale)
    x, nfev = least_squares_trf(fun, jac, x0, lo, hi, x_scale, max_nfev, loss=loss, f_scale=f_scale)
    np.testing.assert_allclose(x, res.x, rtol=1e-9, atol=1e-12)
    assert nfev == res.nfev
    return res


@pytest.fixture
def steps(monkeypatch):
    """Counts of SciPy's ``select_step`` outcomes: inside the bounds, clipped, reflected or Cauchy (while patched)."""
    counts = dict(inside=0, clipped=0, reflected=0, cauchy=0)
    select = scipy_trf.select_step

    def counting(x, J_h, diag_h, g_h, p, p_h, d, Delta, lb, ub, theta):
        inside, ag = scipy_trf.in_bounds(x + p, lb, ub), -d * g_h
        step = select(x, J_h, diag_h, g_h, p, p_h, d, Delta, lb, ub, theta)
        if inside or step[0] is p:
            counts["inside" if inside else "clipped"] += 1
        else:
            cos = step[0] @ ag / (np.linalg.norm(step[0]) * np.linalg.norm(ag))
            counts["cauchy" if abs(cos - 1) < 1e-12 else "reflected"] += 1
        return step

    monkeypatch.setattr(scipy_trf, "select_step", counting)
    return counts


@pytest.mark.parametrize(("seed", "order"), [(0, "C"), (3, "C"), (5, "C"), (5, "F")])
def test_bounded_curve_fit_matches_scipy(seed, order):
    fun, jac_c, rng = _exp_fit(seed, 60, 3)
    jac = (lambda x: np.asfortranarray(jac_c(x))) if order == "F" else jac_c      # NumPy's gradient kernel differs
    lo, hi = np.r_[np.zeros(3), np.full(3, 0.05), -1.0], np.r_[np.full(3, 3.0), np.full(3, 5.0), 1.0]
    x0 = np.r_[rng.uniform(0.2, 2.8, 3), rng.uniform(0.1, 4.5, 3), 0.0]
    res = _compare(fun, jac, x0, lo, hi, np.ones(7), 60)
    assert res.status > 0 and res.nfev > 15


@pytest.mark.parametrize("a0", [0.0, 1e-6])                       # on the lower bound (moved in by 1e-10), near it
def test_start_near_a_bound_reflects_and_ends_on_the_bounds(steps, a0):
    fun, jac, rng = _exp_fit(0, 40, 3)
    lo, hi = np.r_[np.zeros(3), np.full(3, 0.05), -np.inf], np.r_[np.full(3, 3.0), np.full(3, 2.5), np.inf]
    x0 = np.r_[rng.uniform(0, 3, 3), rng.uniform(0.05, 2.5, 3), 0.0]
    x0[0] = a0
    res = _compare(fun, jac, x0, lo, hi, np.r_[np.ones(3), np.full(3, 0.1), 10.0], 60)
    assert res.status > 0 and np.count_nonzero(res.active_mask) >= 2
    assert steps["clipped"] and steps["reflected"] and steps["cauchy"] and steps["inside"]


def test_free_and_half_bounded_parameters_with_extreme_x_scale(steps):
    units = np.r_[1e3, 1e3, 1e3, 1e-3, 1e-3, 1e-3, 1e2]          # the solver's x = true parameters * units
    fun, jac, rng = _exp_fit(2, 120, 3, units=units)
    inf = np.inf
    lo = np.r_[-inf, 0.0, -inf, 0.05, 0.05, 0.05, -inf] * units
    hi = np.r_[inf, 0.4, inf, 2.5, inf, 6.0, inf] * units             # a_1 = 0.4 at the solution
    x0 = np.r_[rng.uniform(0.2, 2.8, 3), rng.uniform(0.1, 2.4, 3), 0.0] * units
    x0[1] = 0.2 * units[1]
    res = _compare(fun, jac, x0, lo, hi, units, 60)
    assert res.status > 0 and res.active_mask[1] == 1 and steps["reflected"] and steps["cauchy"]


@pytest.mark.parametrize("seed", [0, 1])
def test_soft_l1_with_outliers(seed):
    fun, jac, rng = _exp_fit(seed, 250, 6, outliers=12)
    lo, hi = np.r_[np.zeros(6), np.full(6, 0.05), -np.inf], np.r_[np.full(6, 3.0), np.full(6, 4.5), np.inf]
    x0 = np.r_[rng.uniform(0, 3, 6), rng.uniform(0.05, 4.5, 6), 0.0]
    res = _compare(fun, jac, x0, lo, hi, np.r_[np.ones(6), np.full(6, 0.1), 10.0], 60, loss="soft_l1",
                   f_scale=0.15)
    assert res.status > 0 and res.nfev > 15


@pytest.mark.parametrize("loss", ["linear", "soft_l1"])
def test_max_nfev_stops_before_convergence(loss):
    fun, jac, rng = _exp_fit(1, 150, 5)
    lo, hi = np.r_[np.zeros(5), np.full(5, 0.05), -np.inf], np.r_[np.full(5, 3.0), np.full(5, 2.5), np.inf]
    x0 = np.r_[rng.uniform(0, 3, 5), rng.uniform(0.05, 2.5, 5), 0.0]
    res = _compare(fun, jac, x0, lo, hi, np.r_[np.ones(5), np.full(5, 0.1), 10.0], 15, loss=loss, f_scale=0.15)
    assert res.status == 0 and res.nfev == 15


def test_rank_deficient_jacobian_and_infinite_residuals():
    fun, jac, rng = _exp_fit(2, 50, 3)
    calls = dict(infinite=0)

    def fun8(x):                                       # x[7] has no influence; residuals blow up past b_0 = 1.4
        f = fun(x[:7])
        if x[3] > 1.4:
            calls["infinite"] += 1
            f[:5] = np.inf
        return f

    def jac8(x):
        return np.hstack([jac(x[:7]), np.zeros((50, 1))])

    lo, hi = np.r_[np.zeros(3), np.full(3, 0.05), -np.inf, -1.0], np.r_[np.full(3, 3.0), np.full(3, 4.5), np.inf, 1.0]
    x0 = np.r_[rng.uniform(0.2, 2.8, 3), 1.0, rng.uniform(0.1, 4.5, 2), 0.0, 0.5]
    _compare(fun8, jac8, x0, lo, hi, np.ones(8), 40)
    assert calls["infinite"]


def test_rejects_what_scipy_rejects_and_all_infinite_bounds():
    fun, jac, _ = _exp_fit(0, 30, 3)
    x0, lo, hi = np.ones(7), np.zeros(7), np.full(7, 2.0)
    with pytest.raises(ValueError, match="outside"):
        least_squares_trf(fun, jac, x0 + 2, lo, hi, np.ones(7), 20)
    with pytest.raises(ValueError, match="finite bound"):
        least_squares_trf(fun, jac, x0, np.full(7, -np.inf), np.full(7, np.inf), np.ones(7), 20)
    with pytest.raises(ValueError, match="x_scale"):
        least_squares_trf(fun, jac, x0, lo, hi, -np.ones(7), 20)
