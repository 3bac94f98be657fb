"""The profile likelihood of log e, for the broad posteriors a Gaussian describes badly.

At each e on a grid, chi^2 of the contact model (estimator.py, eq. 2) minimised over R and T0:
exp(-dchi2/2) is the likelihood of that e with the nuisances at their best. The classifier
integrates it instead of the Laplace Gaussian when sd(log e) > PROFILE_ABOVE. Coarse to fine: a
grid of R at each e, then parabolic steps that only lower each chi^2, so stopping after any step
(`proceed`, the check's budget) leaves a valid, coarser profile (an upper bound of the refined one).
Imports numpy and budget.py.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from server.identification.budget import PAIRS_PER_EVALUATION

FloatArray = NDArray[np.float64]

#: (R per pair, log w per pair) -> (T0 per pair, weighted residual rows per pair).
Residuals = Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray]]


#: Above this sd(log e) the Gaussian (Laplace) posterior misleads: the likelihood is one-sided
#: for a metal behind a dominant interface resistance (e "at least ~5,000") and flat where the
#: face is held at one temperature with T0 unknown (only e (T_face - T0) is seen). The estimate
#: then carries the profile likelihood of log e instead.
PROFILE_ABOVE = 0.25

#: The profile's grid: log e from 10 to 2e5 W s^0.5 m^-2 K^-1 in steps of 0.15 (16 %, narrower
#: than any posterior that needs a profile).
_PROFILE_LOG_E = np.arange(math.log(10.0), math.log(2e5) + 1e-9, 0.15)

#: R values of the coarse grid, and the refinement steps after it.
_COARSE_R = 9
_STEPS = 5
#: Model evaluations (`budget.Budget`'s unit: a call over the grid's 67 e counts 2) of the
#: coarse stage (the R grid and the fit's R), and of one refinement step (below, at and above).
_PER_CALL = -(-_PROFILE_LOG_E.size // PAIRS_PER_EVALUATION)
PROFILE_COARSE_EVALUATIONS = (_COARSE_R + 1) * _PER_CALL
PROFILE_STEP_EVALUATIONS = 3 * _PER_CALL


def profile_log_e(
    residuals: Residuals,
    r_start_m2k_w: float,
    log_r_bounds: tuple[float, float],
    proceed: Callable[[int], bool] | None = None,
) -> tuple[FloatArray, FloatArray, bool] | None:
    """(log e grid, chi^2 less its minimum, complete) with R and T0 minimised at each e (T0 in
    closed form inside `residuals`, R by a coarse grid then five vectorised parabolic steps in
    log R, within `log_r_bounds`). `residuals` is `estimator.FitProblem.profile`.

    `proceed(n)` (None: always yes) is asked before each model evaluation of the coarse stage
    and before each refinement step, n the evaluations it is about to spend: a no during the
    coarse stage returns None (a few R values are no profile), during the refinement the
    profile so far, with complete False."""
    lo, hi = log_r_bounds
    logw = -_PROFILE_LOG_E
    n = logw.size

    def cost(log_r: FloatArray) -> FloatArray:
        _, res = residuals(np.exp(log_r), logw)
        return np.asarray(np.sum(res**2, axis=1))

    grid = np.linspace(lo, hi, _COARSE_R)
    rows = []
    for g in grid:
        if proceed is not None and not proceed(_PER_CALL):
            return None
        rows.append(cost(np.full(n, g)))
    costs = np.stack(rows)
    k = np.argmin(costs, axis=0)
    x, best = grid[k], costs[k, np.arange(n)]
    # Where the coarse grid's best is next to the fit's R, start there instead.
    x0 = np.full(n, math.log(max(r_start_m2k_w, 1e-5)))
    if proceed is not None and not proceed(_PER_CALL):
        return None
    c0 = cost(x0)
    x, best = np.where(c0 < best, x0, x), np.minimum(c0, best)
    step = 0.5 * (grid[1] - grid[0])
    complete = True
    for _ in range(_STEPS):
        if proceed is not None and not proceed(PROFILE_STEP_EVALUATIONS):
            complete = False
            break
        lo_x, hi_x = np.maximum(x - step, lo), np.minimum(x + step, hi)
        c_lo, c_hi = cost(lo_x), cost(hi_x)
        curv = c_lo - 2.0 * best + c_hi
        move = np.where(curv > 0, 0.5 * step * (c_lo - c_hi) / np.where(curv > 0, curv, 1.0), 0.0)
        xn = np.clip(x + np.clip(move, -step, step), lo, hi)
        cn = cost(xn)
        for cand_x, cand_c in ((lo_x, c_lo), (hi_x, c_hi), (xn, cn)):
            better = cand_c < best
            x, best = np.where(better, cand_x, x), np.where(better, cand_c, best)
        step *= 0.5
    return _PROFILE_LOG_E.copy(), best - float(best.min()), complete
