"""The model against measurements: the MBARI gas-spring logs, identified and cross-predicted.

Per chamber (upper, lower; each its own gas spring, `experiments/mbari_import.py`), every model
is identified on one log (`--fit-log`) and then predicts the other (`--predict-log`) with the
identified parameters and the charge from the other log's first measured pressure alone. The
error measure, the same for every model: RMS and max of p_sim - p_meas in % of the log's
pressure range (max - min of the measured pressure of that chamber).

Models (free parameters in brackets; the dead volume is always free, `geometry.gas_volume`):
- jaxacc BWR + tau [V_g0, tau]: eqs. 1-3, the real-gas EOS and the thermal time constant;
- jaxacc BWR + tau + wall node [V_g0, tau, wall.heat_capacity, wall.ambient_conductance];
- jaxacc ideal gas + tau [V_g0, tau];
- adiabatic [V_g0] (jaxacc BWR, tau = 1e6 s) and isothermal [V_g0] (jaxacc BWR, tau = 1e-3 s);
- the source's polytropic model [V_g0, n_c, n_e, r]: T V^(n-1) constant over each sample
  interval with n = n_c on compression and n_e on expansion, then Newton cooling
  dT/dt = -r (T - T_amb); ideal gas p = m R T / V (fitted by least squares, `polytropic`).

    python experiments/mbari_study.py --fit-log A.exp --predict-log B.exp [--every K] [--name N]
        [--skip-fit S] [--fit-initial-temperature] [--align-fit [correlation|fit]]
        [--tau-scaling mass]

`--align-fit fit` removes one delay of the fitting log's pressure channels behind its position
(experiments/mbari_delay.py); `--tau-scaling mass` carries the gas-wall conductance m c_v / tau
over to the predicted log instead of tau (tau times the ratio of the charges, predicted /
fitted; the polytropic model's cooling rate r divided by it). Both apply to every model alike
(docs/validation.md, "Against measurements").

writes experiments/results/<name>.json and docs/img/<name>.png (pressure overlay with residuals,
and p-V loops, measured against simulated, on the predicted log).
"""

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import mbari_delay
import mbari_import as mi
from common import ROOT, begin, write_results

AMBIENT = mi.AMBIENT
DEADZONE = 0.1  # [m/s], the source's velocity dead zone between polytropic and cooling
MODELS = {
    # name: (gas model, thermal time constant start [s] or fixed, free keys, extra TOML)
    "bwr_tau": ("bwr", 10.0, ["gas.thermal_time_constant"], ""),
    "bwr_tau_wall": (
        "bwr",
        10.0,
        ["gas.thermal_time_constant", "wall.heat_capacity", "wall.ambient_conductance"],
        "[wall]\nheat_capacity = 2000.0\nambient_conductance = 20.0\n",
    ),
    "ideal_tau": ("ideal", 10.0, ["gas.thermal_time_constant"], ""),
    # a leak to a constant outside pressure, both fitted: a crude stand-in for the gas exchange
    # across the piston (the rest pressures drift over the 2022 log); starts at the log's first
    # pressure, i.e. no net leak
    "bwr_tau_leak": (
        "bwr",
        10.0,
        ["gas.thermal_time_constant", "leakage.coefficient", "leakage.outside_pressure"],
        "[leakage]\ncoefficient = 1e-11\noutside_pressure = {p0!r}\n",
    ),
    "adiabatic": ("bwr", 1e6, [], ""),
    "isothermal": ("bwr", 1e-3, [], ""),
}
LABELS = {
    "bwr_tau": "jaxacc BWR + tau",
    "bwr_tau_wall": "jaxacc BWR + tau + wall node",
    "ideal_tau": "jaxacc ideal gas + tau",
    "bwr_tau_leak": "jaxacc BWR + tau + leakage to a fitted pressure",
    "adiabatic": "adiabatic (BWR)",
    "isothermal": "isothermal (BWR)",
    "polytropic": "polytropic n_c, n_e + Newton cooling r (source)",
}


def errors(p_sim, p_meas):
    """RMS and max |p_sim - p_meas| in % of the measured pressure range."""
    import numpy as np

    d = (np.asarray(p_sim) - np.asarray(p_meas)) / float(np.ptp(p_meas)) * 100.0
    if not np.all(np.isfinite(d)):
        return dict(rms=math.inf, max=math.inf)
    return dict(rms=float(np.sqrt(np.mean(d**2))), max=float(np.max(np.abs(d))))


def write_case(folder, name, data, model, rtol, t0=None):
    """Write `<name>.toml` (+ its position CSV and measurement CSV) for one chamber, model;
    with `initial.gas_temperature = t0` when given."""
    gas, tau, _, extra = MODELS[model]
    folder.mkdir(parents=True, exist_ok=True)
    mi.write_csv(folder / f"{name}_x.csv", {"t": data["t"], "x": data["x"]})
    mi.write_csv(folder / f"{name}.csv", data)
    text = mi.config_text(name, data, f"{name}_x.csv", tau=tau, gas_model=gas, rtol=rtol)
    if t0 is not None:
        text = text.replace("[initial]\n", f"[initial]\ngas_temperature = {t0!r}\n")
    (folder / f"{name}.toml").write_text(text + extra.format(p0=float(data["p_gas"][0])))
    return folder / f"{name}.toml", folder / f"{name}.csv"


def fit_jaxacc(folder, chamber, data, model, rtol, iterations, fit_t0=False):
    """Identify `model` on `data` (with the initial gas temperature free when `fit_t0`: a
    log that starts right after a stroke); returns (values, problem, result, diagnostics)."""
    from fitting.diagnostics import assess
    from fitting.loss import Problem
    from fitting.optimize import fit
    from jaxacc.io.config import load
    from jaxacc.io.measurements import experiment, read_measurement

    t0 = AMBIENT if fit_t0 else None
    cfg_path, csv = write_case(folder, chamber, data, model, rtol, t0=t0)
    cfg = load(cfg_path)
    free = ["geometry.gas_volume", *MODELS[model][2]]
    free += ["initial.gas_temperature"] if fit_t0 else []
    problem = Problem([experiment(cfg, read_measurement(csv))], free)
    result = fit(problem, iterations=iterations, progress=False)
    diag = assess(problem, result)
    return result["values"], problem, result, diag


def gas_mass(cfg, values):
    """The charge [kg] of a loaded case with `values` set (the model's own EOS: the first
    pressure at V_gas(0) and the initial temperature)."""
    from jaxacc.physics import parameters as P

    return float(cfg.model.derived(P.set_many(cfg.params, values)).gas_mass)


def simulate_jaxacc(folder, chamber, data, model, values, rtol, fit_mass=None):
    """p_gas of `model` with `values` on `data`, charged with its first measured pressure.
    With `fit_mass` (the fitting log's charge [kg]) the thermal time constant is scaled by the
    charge ratio m / fit_mass: the gas-wall conductance m c_v / tau carries over, not tau.
    Returns (p_gas, V_gas, status, the factor on tau)."""
    import equinox as eqx
    import numpy as np

    import jaxacc
    from jaxacc.io.config import load
    from jaxacc.physics import parameters as P

    cfg_path, _ = write_case(folder, chamber, data, model, rtol)
    cfg = load(cfg_path)
    # the charge is the log's first pressure at the ambient temperature: a fitted initial
    # temperature belongs to the fitting log only
    values = {k: v for k, v in values.items() if k != "initial.gas_temperature"}
    scale = 1.0
    if fit_mass is not None and "gas.thermal_time_constant" in values:
        scale = gas_mass(cfg, values) / fit_mass
        values["gas.thermal_time_constant"] *= scale
    params = P.set_many(cfg.params, values)
    sol = eqx.filter_jit(jaxacc.simulate)(cfg.model, params, cfg.settings)
    return np.asarray(sol.series("p_gas")), np.asarray(sol.series("V_gas")), int(sol.status), scale


def polytropic(t, V, p0, n_c, n_e, r, t_amb=AMBIENT, t0=None, deadzone=DEADZONE, area=1.0):
    """The source's spring model (osrf/mbari_wec_gz, PolytropicPneumaticSpring), re-written
    here: while the piston moves faster than `deadzone` [m/s], p = p_prev (V_prev/V)^n with
    n = n_c compressing and n_e expanding, and T = p V / (m R); slower, Newton cooling
    T += dt r (T_amb - T) and p = m R T / V (ideal gas). Charged with p0 at V[0] and the
    temperature t0 (default t_amb). Returns p at every sample."""
    import numpy as np

    t0 = t_amb if t0 is None else t0
    mR = p0 * V[0] / t0
    out = np.empty_like(V)
    out[0], p, T = p0, p0, t0
    for k in range(1, len(V)):
        dt = t[k] - t[k - 1]
        speed = (V[k] - V[k - 1]) / dt / area
        if speed >= deadzone or speed <= -deadzone:
            p = p * (V[k - 1] / V[k]) ** (n_e if speed > 0 else n_c)
            T = p * V[k] / mR
        else:
            T = T + dt * r * (t_amb - T)
            p = mR * T / V[k]
        out[k] = p
    return out


def fit_polytropic(chamber, data, fit_t0=False):
    """Least-squares fit of (V_g0, n_c, n_e, r[, T0]) of `polytropic` on `data`, the same
    residual as the jaxacc fits (p_sim - p_meas)."""
    import numpy as np
    from scipy.optimize import least_squares

    area = mi.CHAMBERS[chamber][1]
    lo, hi = mi.CHAMBERS[chamber][2]

    def pred(q, d, t0=None):
        V = q[0] - area * d["x"]
        return polytropic(d["t"], V, d["p_gas"][0], q[1], q[2], q[3], t0=t0, area=area)

    def res(q):
        t0 = q[4] if fit_t0 else None
        return (pred(q, data, t0) - data["p_gas"]) / np.ptp(data["p_gas"])

    q0 = [mi.gas_volume(chamber, 0.5 * (lo + hi)), 1.3, 1.3, 0.5] + ([AMBIENT] if fit_t0 else [])
    low = [area * mi.STROKE * 1.001, 1.0, 1.0, 0.0] + ([200.0] if fit_t0 else [])
    high = [1.0, 1.67, 1.67, 50.0] + ([400.0] if fit_t0 else [])
    scale = [0.01, 0.1, 0.1, 0.1] + ([10.0] if fit_t0 else [])
    sol = least_squares(res, q0, bounds=(low, high), x_scale=scale, diff_step=1e-6)
    return sol.x, pred


def load_log(path, every, skip=0.0, align=None, fit_t0=False):
    """Both chambers of a log from `skip` [s] on (time from 0), every `every`-th sample, and the
    delay of its pressure behind the position that was removed. `align`: None (no shift),
    "correlation" (per chamber, the increment correlation `mbari_import.pressure_lag`) or "fit"
    (one delay for both pressure channels, `mbari_delay.log_delay`, the closed-form fits with
    the initial temperature free when `fit_t0`); the shift is taken at the log's own rate.
    Returns ({chamber: data}, {chamber: delay [s]})."""
    import numpy as np

    log = mi.read_exp(path)
    full = {}
    for c in mi.CHAMBERS:
        d = mi.chamber(log, c)
        keep = d["t"] >= skip - 1e-9
        full[c] = {k: v[keep] for k, v in d.items()}
    if align == "fit":
        k_log = mbari_delay.log_delay(full, every, fit_t0)[0]
    out, lags = {}, {}
    for c, d in full.items():
        if align == "fit":
            k = k_log
        elif align == "correlation":
            k = mi.pressure_lag(d)
        else:
            k = 0
        lags[c] = k * float(np.mean(np.diff(d["t"])))
        d = {n: v[::every] for n, v in mi.shift_pressure(d, k).items()}
        d["t"] = d["t"] - d["t"][0]
        out[c] = d
    return out, lags


def run_model(
    folder,
    chamber,
    fit_d,
    pred_d,
    model,
    rtol=1e-7,
    iterations=30,
    fit_t0=False,
    tau_scaling="none",
):
    """Identify `model` on one chamber's fitting log `fit_d` and predict `pred_d` from its first
    pressure sample (with `tau_scaling = "mass"`, tau or the polytropic 1/r times the ratio of
    the charges, predicted / fitted). Returns (the table row, (p_pred, V_pred), the fit's
    diagnostics or None for the polytropic model)."""
    import numpy as np

    from jaxacc.io.config import load

    start = time.perf_counter()
    diagnostics = None
    if model == "polytropic":
        q, pred = fit_polytropic(chamber, fit_d, fit_t0)
        names = ("geometry.gas_volume", "n_c", "n_e", "r", "initial.gas_temperature")
        values = dict(zip(names, map(float, q), strict=False))
        t_fit = values.get("initial.gas_temperature", AMBIENT)
        p_fit = pred(q, fit_d, t_fit)
        area = mi.CHAMBERS[chamber][1]
        v_pred = q[0] - area * pred_d["x"]
        scale = 1.0
        if tau_scaling == "mass":  # m R = p0 V0 / T0, the model's ideal gas
            mr_fit = fit_d["p_gas"][0] * (q[0] - area * fit_d["x"][0]) / t_fit
            scale = float(pred_d["p_gas"][0] * v_pred[0] / AMBIENT / mr_fit)
        p_pred = pred(np.array([*q[:3], q[3] / scale, *q[4:]]), pred_d)
        status = 0
    else:
        values, problem, result, diag = fit_jaxacc(
            folder / "fit", chamber, fit_d, model, rtol, iterations, fit_t0
        )
        values = {k: float(v) for k, v in values.items()}
        p_fit = np.asarray(problem.simulated(result["u"])[0]["p_gas"])
        fit_mass = None
        if tau_scaling == "mass":
            fit_mass = gas_mass(load(folder / "fit" / f"{chamber}.toml"), values)
        p_pred, v_pred, status, scale = simulate_jaxacc(
            folder / "predict", chamber, pred_d, model, values, rtol, fit_mass
        )
        diagnostics = dict(
            std=dict(zip(problem.free.keys, map(float, diag["std"]), strict=True)),
            sigma_estimated=float(problem.experiments[0].sigma["p_gas"]),
            reduced_chi_square=float(diag["reduced_chi_square"]),
            whiteness=diag["whiteness"],
            std_inflation=float(diag["std_inflation"]),
            weak_directions=diag["weak_directions"],
            warnings=diag["warnings"],
            iterations=int(result["iterations"]),
        )
    row = dict(
        values=values,
        dead_volume=mi.dead_volume(chamber, values["geometry.gas_volume"]),
        fit=errors(p_fit, fit_d["p_gas"]),
        predict=errors(p_pred, pred_d["p_gas"]),
        tau_scale=scale,
        status=status,
        seconds=time.perf_counter() - start,
    )
    return row, (p_pred, v_pred), diagnostics


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fit-log", required=True, help=".exp log to identify on")
    ap.add_argument("--predict-log", required=True, help=".exp log to predict")
    ap.add_argument("--every", type=int, default=1, help="keep every K-th sample (default 1)")
    ap.add_argument("--models", default=",".join([*MODELS, "polytropic"]))
    ap.add_argument("--rtol", type=float, default=1e-7)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument(
        "--fit-initial-temperature",
        action="store_true",
        help="free initial.gas_temperature on the fitting log (it starts right after a stroke)",
    )
    ap.add_argument(
        "--skip-fit",
        type=float,
        default=0.0,
        help="drop the fitting log's first S seconds (a stroke still in progress)",
    )
    ap.add_argument(
        "--align-fit",
        nargs="?",
        const="correlation",
        choices=["correlation", "fit"],
        default=None,
        help="shift the fitting log's pressure back by its delay behind the position, found "
        "per chamber by the increment correlation (`correlation`, the default of the bare "
        "flag) or as one delay of the log by closed-form fits (`fit`, experiments/mbari_delay.py)",
    )
    ap.add_argument(
        "--tau-scaling",
        choices=["none", "mass"],
        default="none",
        help="`mass`: the predicted log's thermal time constant (the polytropic model's 1/r) "
        "is the fitted one times the ratio of the charges, predicted / fitted (the gas-wall "
        "conductance m c_v / tau carries over; default `none`: tau itself)",
    )
    ap.add_argument("--name", default="mbari_gas_spring")
    ap.add_argument("--figure", default=None, help="PNG path (default docs/img/<name>.png)")
    args = ap.parse_args(argv)
    machine = begin()

    models = [m.strip() for m in args.models.split(",") if m.strip()]
    fit_log, lags = load_log(
        args.fit_log, args.every, args.skip_fit, args.align_fit, args.fit_initial_temperature
    )
    logs = {"fit": fit_log, "predict": load_log(args.predict_log, args.every)[0]}
    print(f"pressure lag removed from the fitting log [s]: {lags}")
    table, traces, diagnostics = {}, {}, {}
    work = Path(tempfile.mkdtemp(prefix="mbari_"))
    for chamber in mi.CHAMBERS:
        fit_d, pred_d = logs["fit"][chamber], logs["predict"][chamber]
        for model in models:
            row, trace, diag = run_model(
                work / model,
                chamber,
                fit_d,
                pred_d,
                model,
                rtol=args.rtol,
                iterations=args.iterations,
                fit_t0=args.fit_initial_temperature,
                tau_scaling=args.tau_scaling,
            )
            if diag is not None:
                diagnostics[f"{chamber}/{model}"] = diag
            values = row["values"]
            table[f"{chamber}/{model}"] = row
            traces[(chamber, model)] = trace
            print(
                f"{chamber:5s} {model:13s} fit RMS {row['fit']['rms']:.3f} % max "
                f"{row['fit']['max']:.2f} %; predict RMS {row['predict']['rms']:.3f} % max "
                f"{row['predict']['max']:.2f} %; dead volume {row['dead_volume'] * 1e3:.2f} L; "
                f"{values}",
                flush=True,
            )
    ratio = {}
    for chamber in mi.CHAMBERS:
        poly = table.get(f"{chamber}/polytropic")
        best = table.get(f"{chamber}/bwr_tau")
        if poly and best:
            ratio[chamber] = poly["predict"]["rms"] / best["predict"]["rms"]
    figure = Path(args.figure or ROOT / "docs" / "img" / f"{args.name}.png")
    plot(figure, logs["predict"], traces, models)
    path = write_results(
        args.name,
        args,
        machine,
        dict(
            table=table,
            polytropic_over_bwr_tau_predict_rms=ratio,
            fit_log_pressure_lag_removed=lags,
            fit_log_delay_by=args.align_fit,
            diagnostics=diagnostics,
            figure=str(figure.relative_to(ROOT) if figure.is_relative_to(ROOT) else figure),
        ),
    )
    write_table(path)
    return 0


def write_table(results_path):
    """docs/snippets/<name>.md from experiments/results/<name>.json."""
    import json

    record = json.loads(Path(results_path).read_text())
    out = ROOT / "docs" / "snippets" / f"{record['experiment']}.md"
    out.write_text(table_markdown(record))
    print(f"wrote {out.relative_to(ROOT)}")


def table_markdown(record):
    """The comparison table (docs/snippets/<name>.md) from a results record of this script."""
    fig = record["figures"]
    lines = [
        "| model | chamber | fitted: RMS / max [%] | predicted: RMS / max [%] | dead volume [L] |"
        " identified |",
        "|---|---|---|---|---|---|",
    ]
    for key, row in fig["table"].items():
        chamber, model = key.split("/")
        shown = {
            k.split(".")[-1]: v
            for k, v in row["values"].items()
            if k not in ("geometry.gas_volume",)
        }
        ident = ", ".join(f"{k} {v:.4g}" for k, v in shown.items())
        lines.append(
            f"| {LABELS[model]} | {chamber} | {row['fit']['rms']:.2f} / {row['fit']['max']:.1f} | "
            f"{row['predict']['rms']:.2f} / {row['predict']['max']:.1f} | "
            f"{row['dead_volume'] * 1e3:.1f} | {ident} |"
        )
    return "\n".join(lines) + "\n"


def plot(path, logs, traces, models):
    """Pressure overlay with residuals (top two rows) and p-V loops (bottom row) on the
    predicted log, per chamber."""
    import numpy as np
    from matplotlib.figure import Figure

    shown = [m for m in ("bwr_tau", "bwr_tau_wall", "polytropic", "isothermal") if m in models]
    fig = Figure(figsize=(13, 10))
    axes = fig.subplots(3, 2, gridspec_kw=dict(height_ratios=[2, 1, 2]))
    for j, chamber in enumerate(mi.CHAMBERS):
        d = logs[chamber]
        t, p = d["t"], d["p_gas"]
        span = float(np.ptp(p))
        ax, axr, axv = axes[0, j], axes[1, j], axes[2, j]
        ax.plot(t, p / 1e5, color="k", lw=0.8, label="measured")
        V_meas = None
        for m in shown:
            p_sim, V = traces[(chamber, m)]
            V_meas = V if m == "bwr_tau" else V_meas
            ax.plot(t, p_sim / 1e5, lw=0.7, label=LABELS[m])
            axr.plot(t, (p_sim - p) / span * 100, lw=0.6, label=LABELS[m])
            axv.plot(V * 1e3, p_sim / 1e5, lw=0.5, label=LABELS[m])
        if V_meas is not None:
            axv.plot(V_meas * 1e3, p / 1e5, color="k", lw=0.5, label="measured, at BWR + tau's V")
        ax.set_title(f"{chamber} chamber, predicted log")
        ax.set_ylabel("p_gas [bar]")
        axr.set_ylabel("p_sim - p_meas [% of range]")
        axr.set_xlabel("t [s]")
        axv.set_xlabel("V_gas [L] (each model with its own identified dead volume)")
        axv.set_ylabel("p_gas [bar]")
        ax.legend(fontsize=7)
        axv.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
