"""Fits behind paper Figures 2 and 3 (plain numpy, no optimiser dependencies).

* :func:`linear_fit` - policy age against ``E_mu |log pi - log mu|`` (Fig. 2: "grows approximately
  linearly as the policy age grows"), with R^2.
* :func:`fit_adaptive_n` - the exponential form of paper Eq. 7,
  ``n*(p) ~ n_max * exp(-ln(n_max) * min(1, p / d))``, fitted to measured ``n*(p)`` (Fig. 3).
  In log space the model is ``ln n = ln(n_max) * (1 - min(1, p/d))``: for a fixed d it is a
  regression through the origin with a closed-form ``ln n_max``, so the fit is a 1-D search over d
  (log grid, then a golden-section refinement) and needs no starting point.
"""

from __future__ import annotations

import math

import numpy as np


def linear_fit(x, y, weights=None) -> dict[str, float]:
    """Weighted least squares ``y ~ slope * x + intercept``; returns slope, intercept, r2."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    w = np.ones_like(x) if weights is None else np.asarray(weights, np.float64)
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(w) & (w > 0)
    x, y, w = x[ok], y[ok], w[ok]
    if len(x) < 2 or np.ptp(x) == 0:
        return dict(slope=math.nan, intercept=math.nan, r2=math.nan, count=int(len(x)))
    xm, ym = np.average(x, weights=w), np.average(y, weights=w)
    slope = np.sum(w * (x - xm) * (y - ym)) / np.sum(w * (x - xm) ** 2)
    intercept = ym - slope * xm
    return dict(slope=float(slope), intercept=float(intercept),
                r2=r_squared(y, slope * x + intercept, w), count=int(len(x)))


def r_squared(y, y_hat, weights=None) -> float:
    """``1 - SS_res / SS_tot`` (weighted); NaN when y is constant."""
    y, y_hat = np.asarray(y, np.float64), np.asarray(y_hat, np.float64)
    w = np.ones_like(y) if weights is None else np.asarray(weights, np.float64)
    ss_tot = np.sum(w * (y - np.average(y, weights=w)) ** 2)
    if ss_tot <= 0:
        return math.nan
    return float(1.0 - np.sum(w * (y - y_hat) ** 2) / ss_tot)


def eq7(p, n_max: float, d: float, rounded: bool = False) -> np.ndarray:
    """Paper Eq. 7: ``n_max * exp(-ln(n_max) * min(1, p / d))`` (optionally rounded like
    Algorithm 1); 1 at every age for ``n_max = 1``, whatever ``d``."""
    p = np.maximum(np.asarray(p, np.float64), 0.0)
    if n_max == 1.0:  # n = 1 at every age, whatever d (a fit with n_max 1 reports d as NaN)
        return np.ones_like(p)
    n = n_max * np.exp(-math.log(max(n_max, 1e-12)) * np.minimum(1.0, p / d))
    return np.round(n) if rounded else n


def _log_fit_for_d(p, log_n, w, d, log_nmax_bound=math.inf):
    x = 1.0 - np.minimum(1.0, p / d)
    sxx = np.sum(w * x * x)
    if sxx <= 0:
        return 0.0, np.sum(w * log_n**2)
    # The SSE is a parabola in ln n_max, so clipping its minimum to the bound is the constrained fit.
    log_nmax = min(max(0.0, np.sum(w * x * log_n) / sxx), log_nmax_bound)
    return log_nmax, float(np.sum(w * (log_n - log_nmax * x) ** 2))


def fit_adaptive_n(ages, n_star, weights=None, d_bounds=None, n_max_bound=None) -> dict[str, float]:
    """Fit paper Eq. 7 to measured ``(p, n*(p))`` points by least squares in log n.

    Returns ``n_max``, ``d``, ``r2_log`` (R^2 of ln n), ``r2`` (R^2 of n itself) and the
    ``rmse`` of n.  ``d_bounds`` (default: ``[max(p)/1000, 100 * max(p)]``) bounds the search; a d
    at the upper bound means n* did not reach 1 within the measured ages (the decay is not
    identified, only ``n_max`` and the slope ``ln(n_max) / d``): ``d_at_bound``; at the lower
    bound, ``d_at_lower_bound``. Where n_max comes out 1 (n* = 1 everywhere, or n* not falling
    with age), the fit is n = 1 at every age and d is NaN.

    ``n_max_bound`` (the largest n measured, the window N) bounds n_max. Without it, measured ages
    that start above 0 let a step from n* > 1 to n* = 1 be fitted exactly by a d just above the
    youngest age and an n_max that grows without limit (``n_max_extrapolated`` says n_max is
    above every measured n*; ``n_max_at_bound`` that the bound holds it).
    """
    p = np.asarray(ages, np.float64)
    n = np.asarray(n_star, np.float64)
    w = np.ones_like(p) if weights is None else np.asarray(weights, np.float64)
    ok = np.isfinite(p) & np.isfinite(n) & (n >= 1) & np.isfinite(w) & (w > 0)
    p, n, w = np.maximum(p[ok], 0.0), n[ok], w[ok]
    nan = dict(n_max=math.nan, d=math.nan, r2_log=math.nan, r2=math.nan, rmse=math.nan,
               count=int(len(p)), d_at_bound=False, d_at_lower_bound=False, n_max_extrapolated=False,
               n_max_at_bound=False)
    if len(p) < 2:
        return nan
    log_n = np.log(n)
    bound = math.inf if n_max_bound is None else math.log(max(float(n_max_bound), 1.0))
    pmax = max(float(p.max()), 1.0)
    lo, hi = d_bounds if d_bounds is not None else (pmax / 1000.0, 100.0 * pmax)
    grid = np.geomspace(lo, hi, 400)
    sse = np.array([_log_fit_for_d(p, log_n, w, d, bound)[1] for d in grid])
    i = int(np.argmin(sse))
    # Golden-section refinement in log d between the grid neighbours.
    a, b = math.log(grid[max(i - 1, 0)]), math.log(grid[min(i + 1, len(grid) - 1)])
    g = (math.sqrt(5) - 1) / 2
    f = lambda ld: _log_fit_for_d(p, log_n, w, math.exp(ld), bound)[1]
    c, e = b - g * (b - a), a + g * (b - a)
    fc, fe = f(c), f(e)
    for _ in range(60):
        if fc < fe:
            b, e, fe = e, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, e, fe
            e = a + g * (b - a)
            fe = f(e)
    d = math.exp((a + b) / 2)
    if sse[i] < f(math.log(d)):
        d = float(grid[i])
    log_nmax, _ = _log_fit_for_d(p, log_n, w, d, bound)
    n_max = math.exp(min(log_nmax, 700.0))  # exp(709) overflows; such an n_max is flagged below anyway
    pred = eq7(p, n_max, d)
    if log_nmax == 0.0:  # n_max = 1: every d fits (n = 1 at every age), so d is not a result
        d = math.nan
    return dict(
        n_max=float(n_max), d=float(d),
        r2_log=r_squared(log_n, np.log(pred), w), r2=r_squared(n, pred, w),
        rmse=float(np.sqrt(np.average((n - pred) ** 2, weights=w))), count=int(len(p)),
        d_at_bound=bool(d >= hi * 0.999), d_at_lower_bound=bool(d <= grid[1]),
        n_max_extrapolated=bool(n_max > n.max() * (1 + 1e-9)),
        n_max_at_bound=bool(log_nmax >= bound - 1e-12),
    )
