"""Parameter uncertainty from the Gauss-Newton approximation at the optimum.

With residuals scaled by their sensor noise (`fitting.loss`), the covariance of the estimate in
the optimiser's variables u is C_u = s^2 (J^T J)^-1, J = dr/du from `jax.jacfwd` through the
solver. s^2 = loss / (N - n) (reduced chi-square) rescales it when the noise was misjudged or the
model does not fit to the noise level (as `scipy.optimize.curve_fit` with absolute_sigma=False);
for a model that fits and a correct noise estimate s^2 ~ 1. In natural units C_x = D C_u D with
D = diag(dx/du). The correlation matrix is the same in both.
"""

import warnings

import numpy as np

CORRELATION_LIMIT = 0.95
CONDITION_LIMIT = 1e12


class IdentifiabilityWarning(UserWarning):
    """The data cannot separate some of the free parameters."""


def covariance(J, r, dx_du, scale_by_fit=True, keys=()):
    """`(cov, std, corr, problems)` in natural units from the residual Jacobian J (N x n) at the
    optimum, the residuals r and the transform derivatives dx/du. `problems` lists the messages
    of the identifiability check; `keys` name the first columns of J in them (the others are
    nuisance offsets)."""
    J = np.asarray(J, float)
    r = np.asarray(r, float)
    n_res, n = J.shape
    jtj = J.T @ J
    d = np.sqrt(np.diag(jtj))
    d = np.where(d > 0, d, 1.0)
    scaled = jtj / np.outer(d, d)  # unit diagonal: conditioning independent of units
    cond = np.linalg.cond(scaled)
    problems = []
    if not np.isfinite(cond) or cond > CONDITION_LIMIT:
        problems.append(
            f"J^T J is near-singular (condition number {cond:.3g}): some "
            "combination of the free parameters is not determined by the data"
        )
    cov_u = np.linalg.pinv(scaled) / np.outer(d, d)
    if scale_by_fit and n_res > n:
        cov_u = cov_u * float(r @ r) / (n_res - n)
    D = np.asarray(dx_du, float)
    cov = cov_u * np.outer(D, D)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # A parameter the residuals do not depend on at all (a zero column of J) is not determined:
    # its std is infinite, not the 0 that the pseudo-inverse would give.
    undetermined = np.sqrt(np.diag(jtj)) == 0.0
    std = np.where(undetermined, np.inf, std)
    for i in np.nonzero(undetermined)[0]:
        name = keys[i] if i < len(keys) else f"nuisance parameter {i - len(keys)}"
        problems.append(f"{name} has no effect on the residuals: not determined")
    with np.errstate(invalid="ignore", divide="ignore"):
        su = np.sqrt(np.maximum(np.diag(cov_u), 0.0))
        corr = cov_u / np.outer(su, su)
    return cov, std, corr, problems


def check_correlations(keys, corr, problems=(), limit=CORRELATION_LIMIT):
    """Warn (IdentifiabilityWarning) about every pair with |corr| > limit and each problem;
    returns all messages."""
    msgs = list(problems)
    for i in range(len(keys)):
        for j in range(i + 1, len(keys)):
            if abs(corr[i, j]) > limit:
                msgs.append(
                    f"{keys[i]} and {keys[j]} are correlated ({corr[i, j]:+.3f}): the data "
                    "hardly separate them"
                )
    for m in msgs:
        warnings.warn(m, IdentifiabilityWarning, stacklevel=2)
    return msgs
