"""Is the fit trustworthy? Goodness of fit, residual whiteness, bounds, weak directions and
profile-likelihood intervals (docs/fit-diagnostics.md).

The loss of `fitting.loss` is the chi-square of the noise-scaled residuals r_k = (sim - meas) /
sigma. With a model that explains the data and the right noise level, the N residuals at the
optimum are white with unit variance, so:

- the reduced chi-square loss / (N - n) (n: fitted unknowns, nuisance initial-position offsets
  included) is 1 with a standard deviation sqrt(2 / (N - n)) (a few per cent for rig data);
  above `CHI2_LIMIT` = 1.5 (or the chi-square distribution's 0.999 quantile / dof, whichever is
  larger, for small N) the model does not explain the data;
- per experiment and channel, chi2 / n tells where it does not;
- the residuals of each channel are uncorrelated in time: the lag-1 autocorrelation
  rho_1 = sum r_i r_(i+1) / sum r_i^2 is N(0, 1/n) and the number of runs of equal sign of the
  Wald-Wolfowitz runs test is normal with known mean and variance. A systematic misfit (wrong
  model, local minimum) leaves slow structure: rho_1 near 1, far fewer runs. Both z-scores are
  compared with a Bonferroni threshold over all channels and both tests (family-wise false-alarm
  probability `WHITE_ALPHA`).

When residuals are not white, the Gauss-Newton covariance (which assumes independent residuals)
is too small: for residuals that follow an AR(1) process with lag-1 autocorrelation rho, the
variance of a mean over them is (1 + rho) / (1 - rho) times that of independent ones (the
effective number of samples is N (1 - rho) / (1 + rho)). `correlation_inflation` multiplies the
covariance by that factor, from the largest rho of the channels that fail the whiteness test
(nothing for white residuals), says so in a warning, and the weak directions below are found on
the inflated covariance: a real log (docs/validation.md, "Against measurements") has rho ~ 0.98,
a factor ~100 in variance, without which a parameter the data barely touch shows a tiny std.

The Gauss-Newton covariance of `fitting.uncertainty` is local. Two places where it misleads are
flagged here: a parameter that ran to a bound of its transform (log: x -> 0 or infinity; logit:
one end of its interval), whose std is then meaningless (reported null), and the weakly
determined directions of J^T J (eigenvectors of the relative covariance with a large std), named
as combinations of parameters. `profile` computes profile-likelihood intervals: one parameter
held on a grid, the others re-optimised by `fitting.optimize.fit`, the interval being where the
loss rises by less than the chi-square(1) quantile (times the reduced chi-square, as the
Gauss-Newton stds are scaled).
"""

import math
from statistics import NormalDist

import numpy as np

from jaxacc.errors import DataError

CHI2_LIMIT = 1.5
WHITE_ALPHA = 1e-3  # family-wise false-alarm probability of the whiteness tests
BOUND_DECADES = 3.0  # a log-transformed parameter this many decades from its start ran away
LOGIT_EDGE = 1e-6  # a logit-transformed parameter this close (as a fraction) to an end
WEAK_STD = 0.1  # relative std along a direction of J^T J above which it is weakly determined
WEAK_COMPONENT = 0.3  # components of such a direction named in its message
PROFILE_LEVEL = 0.95
MSG_CHI2 = "the model does not explain the data: wrong model, wrong noise level, or a local minimum"


def split_residuals(problem, r):
    """`[{channel: scaled residuals}]`, one dict per experiment, from the residual vector r of
    `problem` (laid out group by group, member by member, as channels x samples,
    `fitting.loss`)."""
    r = np.asarray(r, float)
    out = [None] * len(problem.experiments)
    pos = 0
    for i in (i for idx in problem.groups for i in idx):
        e = problem.experiments[i]
        size = len(e.channels) * len(e.t)
        block = r[pos : pos + size].reshape(len(e.channels), len(e.t))
        pos += size
        out[i] = {c: block[j] for j, c in enumerate(e.channels)}
    if pos != r.size:
        raise ValueError(f"residual vector of length {r.size}, the problem has {pos}")
    return out


def chi2_threshold(dof):
    """Reduced chi-square above which a fit is flagged: `CHI2_LIMIT`, or for few residuals the
    0.999 quantile of chi-square(dof) / dof (Wilson-Hilferty approximation) if larger."""
    if dof <= 0:
        return math.inf
    z = NormalDist().inv_cdf(0.999)
    q = (1 - 2 / (9 * dof) + z * math.sqrt(2 / (9 * dof))) ** 3
    return max(CHI2_LIMIT, q)


def lag1(r):
    """Lag-1 autocorrelation of r and its z-score rho_1 sqrt(n) (N(0, 1) for white noise)."""
    r = np.asarray(r, float)
    ss = float(r @ r)
    if r.size < 3 or ss == 0.0:
        return 0.0, 0.0
    rho = float(r[1:] @ r[:-1]) / ss
    return rho, rho * math.sqrt(r.size)


def runs_z(r):
    """Wald-Wolfowitz runs test on the signs of r: (runs, z-score); z << 0 means too few runs
    (slow structure), z >> 0 too many (alternating)."""
    s = np.asarray(r, float) > 0
    n1, n2 = int(s.sum()), int((~s).sum())
    n = n1 + n2
    runs = 1 + int(np.count_nonzero(s[1:] != s[:-1])) if n else 0
    if n1 == 0 or n2 == 0:
        return runs, -math.inf if n > 1 else 0.0
    mu = 2.0 * n1 * n2 / n + 1.0
    var = (mu - 1.0) * (mu - 2.0) / (n - 1.0)
    return runs, (runs - mu) / math.sqrt(var) if var > 0 else 0.0


def goodness(problem, r, name=lambda e: e.name):
    """Chi-square per experiment and channel (chi2 / n), reduced chi-square, whiteness, and
    their warnings: `dict(reduced_chi_square, dof, chi_square, whiteness, warnings)`.

    `name(experiment)` gives the key of an experiment in the dicts (default: its name)."""
    r = np.asarray(r, float)
    dof = r.size - problem.n_params
    red = float(r @ r) / dof if dof > 0 else math.inf
    blocks = split_residuals(problem, r)
    n_tests = 2 * sum(len(b) for b in blocks)
    z_lim = NormalDist().inv_cdf(1.0 - WHITE_ALPHA / (2 * n_tests))
    chi, white, warnings = {}, {}, []
    limit = chi2_threshold(dof)
    if not red <= limit:
        warnings.append(
            f"reduced chi-square {red:.3g} (> {limit:.3g}, {dof} degrees of freedom): " + MSG_CHI2
        )
    for e, b in zip(problem.experiments, blocks, strict=True):
        key = name(e)
        chi[key], white[key] = {}, {}
        for c, rc in b.items():
            chi[key][c] = float(rc @ rc) / rc.size
            rho, z1 = lag1(rc)
            runs, zr = runs_z(rc)
            ok = abs(z1) <= z_lim and abs(zr) <= z_lim
            white[key][c] = {"lag1": rho, "lag1_z": z1, "runs": runs, "runs_z": zr, "white": ok}
            if not ok:
                warnings.append(
                    f"{key}, channel {c}: residuals are not white (lag-1 autocorrelation "
                    f"{rho:+.2f}, z = {z1:.1f}; runs test z = {zr:.1f}; limit |z| {z_lim:.1f}): "
                    "systematic misfit, the stds are not to be trusted"
                )
    return dict(reduced_chi_square=red, dof=dof, chi_square=chi, whiteness=white, warnings=warnings)


RHO_MAX = 0.999  # lag-1 autocorrelation at which the inflation is capped (factor ~2000)


def correlation_inflation(whiteness):
    """`(factor, warnings)`: the variance factor (1 + rho) / (1 - rho) of the module docstring
    for the largest lag-1 autocorrelation rho among the channels of `whiteness` (`goodness`'s)
    that are not white; 1 when all are white or rho <= 0."""
    worst = None
    for key, chans in whiteness.items():
        for c, w in chans.items():
            if not w["white"] and (worst is None or w["lag1"] > worst[2]):
                worst = (key, c, float(w["lag1"]))
    if worst is None or not worst[2] > 0.0:
        return 1.0, []
    key, c, rho = worst
    rho = min(rho, RHO_MAX)
    factor = (1.0 + rho) / (1.0 - rho)
    return factor, [
        f"stds and weak directions are inflated x{math.sqrt(factor):.3g} for correlated residuals "
        f"({key}, channel {c}: lag-1 autocorrelation {rho:+.3f}, so ~1/{factor:.3g} as many "
        "independent samples as rows); still a local, model-conditional estimate"
    ]


def at_bound(transform, u):
    """Which bound of its transform (`fitting.transforms.Transform`) the unconstrained value u
    sits at: "lower", "upper" or None. Log: more than `BOUND_DECADES` decades below (x -> 0) or
    above (x -> infinity) its start; logit: within `LOGIT_EDGE` (as a fraction) of an end."""
    if transform.kind == "log":
        d = float(u) / math.log(10.0)
        return "lower" if d < -BOUND_DECADES else "upper" if d > BOUND_DECADES else None
    if transform.kind == "logit":
        f = 1.0 / (1.0 + math.exp(-float(u))) if u > -700 else 0.0
        return "lower" if f < LOGIT_EDGE else "upper" if f > 1 - LOGIT_EDGE else None
    return None


def bounds_check(free, u, std):
    """(std with null (NaN) for every parameter at a bound, warnings naming them)."""
    std = np.array(std, float)
    warnings = []
    for i, (k, tr) in enumerate(zip(free.keys, free.transforms, strict=True)):
        side = at_bound(tr, u[i])
        if side is None:
            continue
        std[i] = np.nan
        x = float(tr.forward(u[i]))
        if tr.kind == "log":
            where = "0" if side == "lower" else "infinity"
        else:
            where = f"{tr.ref if side == 'lower' else tr.ref + tr.scale:g}"
        warnings.append(
            f"{k} = {x:.3g} ran to the {side} bound ({where}) of its transform: its std is not "
            "defined (null) and the fit is likely a spurious minimum; start elsewhere or fix it"
        )
    return std, warnings


def weak_directions(keys, values, cov, skip=()):
    """Weakly determined directions of J^T J: eigenvectors of the relative covariance
    C_ij / (|x_i| |x_j|) (parameters in `skip` left out) whose std exceeds `WEAK_STD`.
    Returns `[{"std": s, "direction": {key: weight}}]` and their warnings."""
    keep = [i for i in range(len(keys)) if i not in set(skip) and values[i] != 0.0]
    if not keep:
        return [], []
    x = np.abs(np.asarray(values, float)[keep])
    c = np.asarray(cov, float)[np.ix_(keep, keep)] / np.outer(x, x)
    if not np.all(np.isfinite(c)):
        return [], []
    lam, vec = np.linalg.eigh(c)
    out, warnings = [], []
    for j in np.argsort(lam)[::-1]:
        s = math.sqrt(max(lam[j], 0.0))
        if s <= WEAK_STD:
            break
        v = vec[:, j] * np.sign(vec[np.argmax(np.abs(vec[:, j])), j])
        direction = {keys[i]: float(w) for i, w in zip(keep, v, strict=True)}
        out.append({"std": s, "direction": direction})
        named = [(k, w) for k, w in direction.items() if abs(w) >= WEAK_COMPONENT]
        text = " ".join(f"{w:+.2f} {k}" for k, w in named)
        warnings.append(
            f"weakly determined direction: {text} (relative changes; 1 std along it is "
            f"{100 * s:.0f} %): the data hardly constrain this combination"
        )
    return out, warnings


class _Held:
    """`problem` with its free parameter `index` held at the unconstrained value `u_fixed`, the
    other entries of u free (starting at `u_start` without entry `index`): what
    `fitting.optimize.fit` needs (u0, residuals, jacobian, values, free.keys), reusing the compiled
    Jacobian of `problem` (its column `index` dropped)."""

    class _Free:
        def __init__(self, keys):
            self.keys = keys

    def __init__(self, problem, index, u_fixed, u_start):
        self.problem, self.index, self.u_fixed = problem, index, float(u_fixed)
        self._u0 = np.delete(np.asarray(u_start, float), index)
        self.free = self._Free([k for i, k in enumerate(problem.free.keys) if i != index])

    def full(self, v):
        return np.insert(np.asarray(v, float), self.index, self.u_fixed)

    def u0(self):
        return self._u0.copy()

    def residuals(self, v):
        return self.problem.residuals(self.full(v))

    def jacobian(self, v):
        (r, status), J = self.problem.jacobian(self.full(v))
        return (r, status), np.delete(np.asarray(J), self.index, axis=1)

    def values(self, v):
        return self.problem.values(self.full(v))


def _crossing(a, b, da, db, q):
    """Offset where the profile rises through q between (a, da) and (b, db), linear in
    sqrt(delta) (exact for a quadratic profile)."""
    sa, sb = math.sqrt(max(da, 0.0)), math.sqrt(max(db, 0.0))
    sq = math.sqrt(q)
    return a + (b - a) * (sq - sa) / (sb - sa) if sb > sa else b


def profile(
    problem,
    u_hat,
    loss_hat,
    std_u,
    keys=None,
    scale=1.0,
    level=PROFILE_LEVEL,
    steps=(1.0, 2.0, 3.0, 4.5),
    max_step=1.0,
    iterations=10,
):
    """Profile-likelihood intervals of the free parameters `keys` (default all).

    For each key, u_k is moved away from the optimum `u_hat` (loss `loss_hat`) in both
    directions by `steps` x the Gauss-Newton std in u (`std_u`, capped at `max_step` per grid
    point), the other parameters (nuisance offsets included) re-optimised from the previous grid
    point by `fitting.optimize.fit`. The interval ends where the loss rises by
    q = chi2_1(level) x `scale` (the reduced chi-square when > 1), interpolated between grid
    points; an end that is not reached on the grid (or where the simulation fails) is None.

    Returns (`{key: {"low", "high", "level", "points": [[x, delta_loss], ...]}}`, warnings).
    A profile point with a lower loss than the optimum is reported: the fit is not at the
    minimum.
    """
    from .optimize import fit

    q = NormalDist().inv_cdf(0.5 + level / 2) ** 2 * max(scale, 1.0)
    keys = list(problem.free.keys) if keys is None else list(keys)
    u_hat = np.asarray(u_hat, float)
    out, warnings = {}, []
    for key in keys:
        i = problem.free.keys.index(key)
        tr = problem.free.transforms[i]
        h = float(std_u[i]) if np.isfinite(std_u[i]) and std_u[i] > 0 else max_step
        points, ends, best = [], {}, None
        for side in (-1.0, 1.0):
            prev_off, prev_d, start = 0.0, 0.0, u_hat
            ends[side] = None
            for s in steps:
                off = side * min(s * h, s * max_step)
                try:
                    res = fit(
                        _Held(problem, i, u_hat[i] + off, start),
                        iterations=iterations,
                        progress=False,
                    )
                except DataError:  # the simulation fails at this start: the profile ends there
                    break
                if not np.isfinite(res["loss"]):
                    break
                d = float(res["loss"]) - float(loss_hat)
                points.append([float(tr.forward(u_hat[i] + off)), d])
                if best is None or d < best[1]:
                    best = (float(tr.forward(u_hat[i] + off)), d)
                if d >= q:
                    ends[side] = _crossing(prev_off, off, prev_d, d, q)
                    break
                prev_off, prev_d = off, d
                start = np.insert(np.asarray(res["u"], float), i, u_hat[i] + off)
        lo = None if ends[-1.0] is None else float(tr.forward(u_hat[i] + ends[-1.0]))
        hi = None if ends[1.0] is None else float(tr.forward(u_hat[i] + ends[1.0]))
        points.sort()
        out[key] = {"low": lo, "high": hi, "level": level, "threshold": q, "points": points}
        for name, v in (("lower", lo), ("upper", hi)):
            if v is None:
                warnings.append(
                    f"{key}: the profile likelihood does not reach its {level:.0%} threshold on "
                    f"the {name} side: the data do not bound it there"
                )
        if best is not None and best[1] < -1e-6 * max(float(loss_hat), 1.0):
            warnings.append(
                f"{key}: the profile found a lower loss (by {-best[1]:.3g}) at {best[0]:.6g}: "
                "the fit did not reach the minimum"
            )
    return out, warnings


def assess(problem, result, profile_keys=(), profile_iterations=10):
    """Everything `jaxacc fit` reports about the optimum `result` of `fitting.optimize.fit` on
    `problem`: Gauss-Newton stds and correlations of the free parameters (null std at a bound),
    goodness of fit, whiteness, weak directions, profile intervals of `profile_keys`, and the
    warnings of all of them (identifiability ones included), in that order."""
    from .uncertainty import check_correlations, covariance

    u = np.asarray(result["u"], float)
    n = len(problem.free)
    cov, std, corr, problems = covariance(
        result["J"], result["r"], problem.dx_du(u), keys=problem.free.keys
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        std_u = std / np.abs(problem.dx_du(u))
    std, corr, cov = std[:n], corr[:n, :n], cov[:n, :n]
    fit_ = goodness(problem, result["r"])
    inflation, inflation_msgs = correlation_inflation(fit_["whiteness"])
    std, std_u, cov = std * math.sqrt(inflation), std_u * math.sqrt(inflation), cov * inflation
    std, bound_msgs = bounds_check(problem.free, u[:n], std)
    skip = [i for i in range(n) if np.isnan(std[i])]
    values = [float(result["values"][k]) for k in problem.free.keys]
    weak, weak_msgs = weak_directions(problem.free.keys, values, cov, skip)
    import warnings as _w

    with _w.catch_warnings():
        _w.simplefilter("ignore")
        corr_msgs = check_correlations(problem.free.keys, corr, problems)
    prof, prof_msgs = {}, []
    if profile_keys:
        prof, prof_msgs = profile(
            problem,
            u,
            result["loss"],
            std_u,
            keys=profile_keys,
            scale=fit_["reduced_chi_square"] * inflation,
            iterations=profile_iterations,
        )
    return dict(
        std=std,
        corr=corr,
        cov=cov,
        weak_directions=weak,
        profile=prof,
        **{k: fit_[k] for k in ("reduced_chi_square", "dof", "chi_square", "whiteness")},
        std_inflation=math.sqrt(inflation),
        warnings=fit_["warnings"] + inflation_msgs + bound_msgs + corr_msgs + weak_msgs + prof_msgs,
    )
