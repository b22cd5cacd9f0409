"""The global identification strategy: data-driven starts, a batched multi-start design, and
Levenberg-Marquardt polishing of the best few (`fit_global`).

Why: the Levenberg-Marquardt loop of `fitting.optimize` finds the local minimum nearest to its
start, and the friction parameters of LuGre have several (F_v -> 0 with F_C up; v_S large
turning the Stribeck curve into a constant F_S). A start inside the basin of the truth is
found three ways, from cheapest to dearest:

1. **From the data, without a solve** (`data_start`). The force balance of the piston (paper
   eqs. 4-5) gives the friction force from the measured channels,
   F_mu = (p_hyd - p_gas) A - m_p a - m_p g sin(theta), with v and a from a Savitzky-Golay
   derivative of the measured x. At steady sliding F_mu is the Stribeck curve (paper eqs. 6-10
   with dz/dt = 0), F(v) = sign(v) (F_C + (F_S - F_C) exp(-(v/v_S)^2)) + F_v v: linear in
   (F_C, F_S - F_C, F_v) for a fixed v_S, so a non-negative linear least squares per v_S on a
   log grid (a 1-D search) gives all four (the paper's section 5.2 calibration, done as one
   regression). The precharge follows from p_gas at rest at the first samples: the model's
   initial-state pressure is matched to it (a few secant steps through `model.initial_state`,
   so the BWR equation of state is respected).
2. **A design around it**: a scrambled Sobol design (`scipy.stats.qmc`) in the transformed
   space u of `fitting.transforms`, a factor `spread` (default 3) each way for every free key
   (u is the log of the relative change for positive keys), narrower for the keys the data
   determine directly, plus the user's start and the data start themselves. All of them are
   evaluated by `Problem.loss_batch`, one after the other through the one compiled program
   of the simulated channels that the polish's trial points use too.
3. **Polish**: the `polish` best candidates (distinct in u) are each run to convergence by
   Levenberg-Marquardt; the lowest is the answer and every distinct minimum found is listed,
   best first (`result["minima"]`, docs/fit-diagnostics.md), so a user sees whether other answers
   exist and how much worse they fit. A polish whose iterate comes within `DISTINCT` of a
   minimum an earlier polish found, at a loss no lower, stops there: it has joined that minimum
   (the same one to `distinct`), and its last iterations would only converge it again
   (measured on the 125 mm rig case: the second polish joined after 13 of its 19 iterations).

Measured on the virtual rig (`experiments/bench_fit.py`): see `docs/fit.md`.
"""

import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxacc.errors import ConfigError, DataError
from jaxacc.physics import parameters as P
from jaxacc.physics.gas_spring import is_gas_spring

from .optimize import fit

FRICTION = ("friction.coulomb", "friction.static", "friction.viscous", "friction.stribeck_velocity")
PRECHARGE = "gas.precharge_pressure"
STRIBECK_GRID = np.geomspace(2e-4, 0.1, 61)  # [m/s] v_S candidates of the 1-D search
SAVGOL_WINDOW = 0.3  # [s] of the Savitzky-Golay derivative of x
# [m/s] slowest sample counted as steady sliding. Measured on the 125 mm rig case (truth
# v_S = 3 mm/s): 2 mm/s gives F_S and v_S within 1 % and 12 % for windows 0.1-0.5 s, 0.5 mm/s
# lets pre-sliding samples pull v_S to 8-80 mm/s.
V_SLIDE = 2e-3
DISTINCT = 0.05  # two minima are the same when every u differs by less (5 % for log keys)
# Half-widths (factors) of the design for the keys read off the data: the force balance gives
# F_C and F_v to ~10 % and the precharge to ~0.1 %, but F_S and v_S less well (the Stribeck
# bump lies at the low velocities where pre-sliding and smoothing distort the force balance).
DATA_SPREAD = {
    "friction.coulomb": 1.3,
    "friction.static": 1.5,
    "friction.viscous": 1.5,
    "friction.stribeck_velocity": 3.0,
    PRECHARGE: 1.01,
}


# --- 1. starts from the data ------------------------------------------------------------------
def force_balance(e):
    """(v, F_mu) samples of experiment `e` [m/s, N] from its measured x, p_gas and p_hyd, or None
    when it does not measure all three (paper eqs. 4-5 solved for the friction force)."""
    from scipy.signal import savgol_filter

    if not {"x", "p_gas", "p_hyd"} <= set(e.data):
        return None
    t = np.asarray(e.t)
    dt = float(np.mean(np.diff(t)))
    n = max(7, int(round(SAVGOL_WINDOW / dt)) | 1)
    if len(t) < n + 2:
        return None
    x = np.asarray(e.data["x"])
    v = savgol_filter(x, n, 3, deriv=1, delta=dt)
    a = savgol_filter(x, n, 3, deriv=2, delta=dt)
    g = e.params.geometry
    area, mass = float(g.area), float(g.piston_mass)
    dp = savgol_filter(np.asarray(e.data["p_hyd"]) - np.asarray(e.data["p_gas"]), n, 3)
    weight = mass * 9.80665 * math.sin(float(g.inclination))
    return v, dp * area - mass * a - weight


def stribeck_fit(v, force, v_s=None, v_min=None):
    """`{F_C, F_S, F_v, v_S}` of the Stribeck curve fitted to sliding samples (v, F) [m/s, N].

    Linear least squares in (F_C, F_S - F_C, F_v) >= 0 for each v_S of `STRIBECK_GRID` (or only
    `v_s` when given); the v_S with the least squared error wins. Samples slower than `v_min`
    (default `V_SLIDE`) are left out: there the piston sticks or
    is in pre-sliding, where the force is the bristle force, not the steady curve, and the
    smoothed velocity lags at reversals. Without `v_s`, only v_S >= v_min / 2 are tried (a
    smaller v_S has its Stribeck bump entirely among the left-out samples).
    """
    from scipy.optimize import lsq_linear

    v, force = np.asarray(v, float), np.asarray(force, float)
    v_min = V_SLIDE if v_min is None else v_min
    sel = np.abs(v) > v_min
    v, force = v[sel], force[sel]
    if len(v) < 10:
        return None
    best = None
    grid = [v_s] if v_s is not None else STRIBECK_GRID[STRIBECK_GRID >= 0.5 * v_min]
    for vs in grid:
        A = np.column_stack([np.sign(v), np.sign(v) * np.exp(-((v / vs) ** 2)), v])
        sol = lsq_linear(A, force, bounds=(0.0, np.inf))
        if best is None or sol.cost < best[0]:
            best = (sol.cost, vs, sol.x)
    _, vs, (fc, bump, fv) = best
    return dict(zip(FRICTION, (fc, fc + bump, fv, vs), strict=True))


def precharge_from_rest(e, steps=4):
    """The precharge [Pa] whose initial state reproduces the measured p_gas at rest, from the
    samples before the piston first moves (x within 5 noise sigma of its first value), or
    None when `e` does not measure p_gas."""
    if "p_gas" not in e.data:
        return None
    p_gas = np.asarray(e.data["p_gas"])
    n = len(p_gas)
    if "x" in e.data:
        x = np.asarray(e.data["x"])
        moved = np.nonzero(np.abs(x - x[0]) > 5.0 * e.sigma.get("x", 0.0))[0]
        n = int(moved[0]) if len(moved) else n
    n = max(1, min(n, 200))
    target = float(np.mean(p_gas[:n]))
    model, params = e.model, e.params

    @jax.jit
    def rest_pressure(pc):
        p = P.set(params, PRECHARGE, pc)
        y0 = model.initial_state(p, model.derived(p))
        return y0[model.index("p_hyd")] - p.geometry.weight_pressure

    pc = float(P.get(params, PRECHARGE))
    for _ in range(steps):  # p_gas at rest is nearly proportional to the gas mass
        pc *= target / float(rest_pressure(jnp.asarray(pc)))
    return pc


def data_start(problem):
    """`{key: value}` for the free keys the measurements determine without a solve: the
    Stribeck parameters (`stribeck_fit` on the force balance of every experiment that measures
    x, p_gas and p_hyd) and the precharge (`precharge_from_rest`). Keys not free, or not
    determinable from the data given, are left out."""
    keys = set(problem.free.keys)
    out = {}
    fric = [k for k in FRICTION if k in keys]
    if fric:
        pairs = [fb for e in problem.experiments if (fb := force_balance(e)) is not None]
        if pairs:
            v = np.concatenate([p[0] for p in pairs])
            f = np.concatenate([p[1] for p in pairs])
            v_s = None
            if FRICTION[3] not in keys:
                v_s = float(P.get(problem.experiments[0].params, FRICTION[3]))
            est = stribeck_fit(v, f, v_s)
            if est is not None:
                out.update({k: float(est[k]) for k in fric if est[k] > 0.0})
    model0 = problem.experiments[0].model
    if PRECHARGE in keys and not model0.mass_given and not is_gas_spring(model0):
        vals = [pc for e in problem.experiments if (pc := precharge_from_rest(e)) is not None]
        if vals:
            out[PRECHARGE] = float(np.median(vals))
    return {k: v for k, v in out.items() if _inside(problem, k, v)}


def _inside(problem, key, value):
    """Whether `value` lies strictly inside the range of `key`'s fit transform."""
    tr = problem.free.transforms[problem.free.keys.index(key)]
    try:
        return math.isfinite(tr.inverse(value))
    except (ValueError, ZeroDivisionError):
        return False


# --- 2. the design ----------------------------------------------------------------------------
def design(problem, centre, n, spread=3.0, from_data=(), seed=0):
    """`n` points of a scrambled Sobol design in u around the u-vector `centre`: +-log(spread)
    in every free coordinate (a factor `spread` each way for log-transformed keys), narrower
    (`DATA_SPREAD`) for the keys in `from_data` (read off the data); nuisance coordinates stay
    at `centre`."""
    from scipy.stats import qmc

    k = len(problem.free)
    half = np.log(
        [DATA_SPREAD.get(key, 1.5) if key in from_data else spread for key in problem.free.keys]
    )
    m = max(1, math.ceil(math.log2(max(n, 1))))
    pts = qmc.Sobol(k, scramble=True, seed=seed).random_base2(m)[:n]
    U = np.tile(np.asarray(centre, float), (n, 1))
    U[:, :k] += (2.0 * pts - 1.0) * half
    return U


def distinct(points, tol=DISTINCT):
    """Indices of the rows of `points` (sorted best first) that differ from every earlier kept
    row by more than `tol` in some coordinate."""
    kept = []
    for i, p in enumerate(points):
        if all(np.max(np.abs(p - points[j])) > tol for j in kept):
            kept.append(i)
    return kept


def joins_minimum(results, u, loss, k):
    """Whether the iterate u (loss `loss`) of a polish has reached a minimum of `results`
    (earlier polishes' `fit` results): every one of the first `k` coordinates within `DISTINCT`
    of it (the same minimum to `distinct`), at a loss no lower. Only converged polishes count:
    one that stopped at its iteration limit, or itself joined, is not a minimum to join."""
    return any(
        r["converged"] and loss >= r["loss"] and np.max(np.abs(u[:k] - r["u"][:k])) <= DISTINCT
        for r in results
    )


# --- 3. the strategy --------------------------------------------------------------------------
def fit_global(
    problem,
    starts=32,
    polish=3,
    iterations=30,
    adam_steps=0,
    spread=3.0,
    seed=0,
    out_dir=None,
    resume=False,
    progress=True,
    log=None,
):
    """Global fit of `problem`: data start, `starts` design points and the user's start
    evaluated, the `polish` best (distinct) polished by Levenberg-Marquardt
    (`fitting.optimize.fit`, up to `iterations` each, after `adam_steps` Adam steps). Returns
    the `fit` result of the best, with `"minima"` (distinct minima, best first:
    `{"loss", "values"}`) and `"strategy"` (the data start, the candidate losses, iterations
    and seconds per stage).

    `out_dir`: the best minimum is checkpointed there, with the minima; `resume=True` continues
    from that checkpoint, and `starts=0` is the local fit from the user's start alone.
    """
    if starts < 0 or polish < 1:
        raise ConfigError(f"--starts must be >= 0 (got {starts}) and polish >= 1 (got {polish})")
    if resume or starts == 0:
        return fit(
            problem,
            iterations=iterations,
            adam_steps=adam_steps,
            out_dir=out_dir,
            resume=resume,
            progress=progress,
        )
    say = log or (lambda msg: None)
    k = len(problem.free)
    timing = {}
    t0 = time.perf_counter()
    u_user = problem.u0()
    # traced here one after the other, compiled in the background in that order: the design's
    # program first, which compiles while the Jacobians trace (reusing the design's trace of
    # the solves), then each group's Jacobian, which compiles while the next traces and the
    # design runs
    problem.prepare(u_user, jacobian=False)
    problem.prepare(u_user)
    timing["trace"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ds = data_start(problem)
    u_data = problem.u0({**problem.free.initial, **ds})
    timing["data_start"] = time.perf_counter() - t0
    say(f"data start: {', '.join(f'{key} = {v:.5g}' for key, v in ds.items()) or 'none'}")
    cand = [u_user, u_data] if ds else [u_user]
    if starts > 0:
        cand += list(design(problem, u_data, starts, spread, list(ds), seed))
    U = np.asarray(cand)
    t0 = time.perf_counter()
    losses, status = problem.loss_batch(U, progress=progress)
    losses = np.where(np.asarray(status) == 0, np.asarray(losses), np.inf)
    losses = np.where(np.isfinite(losses), losses, np.inf)
    timing["design"] = time.perf_counter() - t0
    order = np.argsort(losses, kind="stable")
    order = [i for i in order if np.isfinite(losses[i])]
    if not order:
        order = [0]  # everything failed: let fit() report the failure at the user's start
    picks = [order[i] for i in distinct(U[order, :k])][:polish]
    say(
        f"design: {len(U)} candidates in {timing['design']:.1f} s (user start: loss "
        f"{losses[0]:.6g}; data start: {losses[1] if ds else math.nan:.6g}); polishing "
        + ", ".join(f"#{i} ({losses[i]:.6g})" for i in picks)
    )
    t0 = time.perf_counter()
    results = []
    failed = []

    def joins(u, loss):  # at a minimum polished already: it would end there (`fit`'s joins)
        return joins_minimum(results, u, loss, k)

    for j, i in enumerate(picks):
        try:
            res = fit(
                problem,
                iterations=iterations,
                adam_steps=adam_steps,
                u_start=U[i],
                progress=progress and j == 0,
                joins=joins,
            )
        except DataError as e:  # a forward solve succeeded there, its Jacobian did not
            failed.append(e)
            say(f"polish {j + 1}/{len(picks)}: candidate #{i} skipped: {e}")
            continue
        results.append(res)
        joined = " (joined a minimum found already: stopped there)" if res["joined"] else ""
        say(
            f"polish {j + 1}/{len(picks)}: loss {res['loss']:.6g} in {res['iterations']} it{joined}"
        )
    if not results:
        raise failed[0]
    timing["polish"] = time.perf_counter() - t0
    results.sort(key=lambda r: r["loss"])
    keep = distinct(np.array([r["u"][:k] for r in results]))
    minima = [
        {
            "loss": float(results[i]["loss"]),
            "values": {a: float(b) for a, b in results[i]["values"].items()},
        }
        for i in keep
    ]
    best = results[0]
    if out_dir is not None:  # the record of the answer: a checkpoint that --resume continues
        best = fit(
            problem,
            iterations=iterations,
            u_start=best["u"],
            out_dir=out_dir,
            progress=False,
            minima=minima,
        )
        best["iterations"] += results[0]["iterations"]
        best["history"] = results[0]["history"] + best["history"]
    best["minima"] = minima
    best["strategy"] = dict(
        data_start=ds,
        candidates=len(U),
        polished=len(picks),
        candidate_losses=[float(x) for x in losses],
        seconds=timing,
        iterations=[int(r["iterations"]) for r in results],
    )
    return best
