"""Import the MBARI gas-spring logs (`.exp`) as jaxacc gas springs: one per chamber.

The logs (osrf/mbari_wec_gz, Apache 2.0; tests/data/mbari/ has a decimated copy with its
LICENSE) record the piston position `Pos(in)` and the absolute gas pressures
`UpperSpringPressure(psia)`, `LowerSpringPressure(psia)` at 50 Hz. Each chamber is its own gas
spring (the source's geometry, position x_m [m] from the log):

    upper:  V = Vd_u + A_u x_m,            A_u = 0.0127 m^2
    lower:  V = Vd_l + A_l (S - x_m),      A_l = 0.0115 m^2,  S = 2.03 m (stroke)

In jaxacc's convention (docs/model.md: x = 0 where the gas volume is largest, V = V_g0 - A x)
that is x = S - x_m, V_g0 = Vd_u + A_u S for the upper chamber and x = x_m, V_g0 = Vd_l + A_l S
for the lower one; the dead volume (unknown within a factor ~1.5, README of the logs) is
V_g0 - A S, so fitting `geometry.gas_volume` fits it.

    python experiments/mbari_import.py LOG.exp --out runs/mbari/NAME [--every K]

writes, per chamber, `<chamber>.csv` (t, x, p_gas: the measurement of `jaxacc fit`),
`<chamber>_x.csv` (t, x: the position input) and `<chamber>.toml` (a gas-spring config charged
with the first measured pressure: `initial.gas_pressure`).
"""

import argparse
import math
from pathlib import Path

import numpy as np

INCH = 0.0254  # [m]
PSI = 6894.757  # [Pa]
STROKE = 2.03  # [m]
CHAMBERS = {
    # name: (pressure column, piston area [m^2], quoted dead volumes [m^3] (low, high))
    "upper": ("UpperSpringPressure(psia)", 0.0127, (0.0172, 0.0266)),
    "lower": ("LowerSpringPressure(psia)", 0.0115, (0.0363, 0.0546)),
}
COLUMNS = ("time(s)", "Pos(in)", *(c[0] for c in CHAMBERS.values()))
AMBIENT = 283.15  # [K], the source's surroundings (sea water)


def read_exp(path):
    """`{column: array}` of the columns of `COLUMNS` in a `.exp` log (whitespace separated, one
    header line starting with '#', comma-separated names)."""
    path = Path(path)
    with path.open() as f:
        header = f.readline().lstrip("#").strip().split(",")
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise ValueError(f"{path}: no column {missing[0]!r} in the header")
    data = np.loadtxt(path, comments="#", usecols=[header.index(c) for c in COLUMNS], ndmin=2)
    return {c: data[:, j] for j, c in enumerate(COLUMNS)}


def source_volume(chamber, x_m, dead_volume):
    """The gas volume [m^3] as the source states it, at its position x_m [m]."""
    area = CHAMBERS[chamber][1]
    return dead_volume + area * (x_m if chamber == "upper" else STROKE - x_m)


def chamber(log, name):
    """`{t, x, p_gas}` of one chamber in jaxacc's convention (SI; t from 0), with its area."""
    x_m = log["Pos(in)"] * INCH
    return dict(
        t=log["time(s)"] - log["time(s)"][0],
        x=STROKE - x_m if name == "upper" else x_m,
        p_gas=log[CHAMBERS[name][0]] * PSI,
    )


def pressure_lag(data, max_lag=0.6):
    """How many samples the pressure channel lags the position: the shift k in [0, max_lag]
    that maximises the correlation of the increments dx[i] and dp[i + k] (the sign of
    dp/dx is the same at every stroke: compression raises p). 0 on a log without lag."""
    dt = float(np.mean(np.diff(data["t"])))
    dx, dp = np.diff(data["x"]), np.diff(data["p_gas"])
    scores = [np.corrcoef(dx[: len(dx) - k], dp[k:])[0, 1] for k in range(int(max_lag / dt) + 1)]
    return int(np.argmax(scores))


def shift_pressure(data, k):
    """`data` with p_gas[i] replaced by p_gas[i + k] (the last k samples dropped)."""
    if k == 0:
        return dict(data)
    n = len(data["t"]) - k
    return dict(t=data["t"][:n], x=data["x"][:n], p_gas=data["p_gas"][k:])


def gas_volume(name, dead_volume):
    """V_g0 [m^3] (jaxacc's volume at x = 0) of a chamber with the given dead volume."""
    return dead_volume + CHAMBERS[name][1] * STROKE


def dead_volume(name, v_g0):
    """The dead volume [m^3] of a chamber whose jaxacc V_g0 is `v_g0`."""
    return v_g0 - CHAMBERS[name][1] * STROKE


def piston_diameter(name):
    """The diameter [m] whose circle has the chamber's area (jaxacc's A = pi D^2 / 4)."""
    return math.sqrt(4.0 * CHAMBERS[name][1] / math.pi)


def config_text(name, data, input_file, tau=5.0, gas_model="bwr", ambient=AMBIENT, rtol=1e-7):
    """A gas-spring config of the chamber: the middle of the quoted dead volumes, charged with
    the first measured pressure at the ambient temperature."""
    lo, hi = CHAMBERS[name][2]
    t = data["t"]
    return f"""# {name} chamber of an MBARI gas-spring log (experiments/mbari_import.py)
[input]
kind = "position"
file = "{input_file}"

[geometry]
piston_diameter = {piston_diameter(name)!r}
gas_volume = {gas_volume(name, 0.5 * (lo + hi))!r}

[gas]
model = "{gas_model}"
thermal_time_constant = {tau!r}

[ambient]
temperature = {ambient!r}

[initial]
gas_pressure = {float(data["p_gas"][0])!r}

[simulation]
duration = {float(t[-1])!r}
sample_rate = {1.0 / float(np.mean(np.diff(t)))!r}
rtol = {rtol!r}
atol = 1e-9
"""


def write_csv(path, columns):
    names = list(columns)
    data = np.column_stack([columns[n] for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")


def write_chambers(log_path, out, every=1):
    """Write `<chamber>.csv`, `<chamber>_x.csv` and `<chamber>.toml` for both chambers of a log
    (every `every`-th sample); returns the paths."""
    log = read_exp(log_path)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name in CHAMBERS:
        d = {k: v[::every] for k, v in chamber(log, name).items()}
        write_csv(out / f"{name}.csv", d)
        write_csv(out / f"{name}_x.csv", {"t": d["t"], "x": d["x"]})
        (out / f"{name}.toml").write_text(config_text(name, d, f"{name}_x.csv"))
        written += [out / f"{name}.csv", out / f"{name}_x.csv", out / f"{name}.toml"]
    return written


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", help="an .exp log")
    ap.add_argument("--out", required=True, help="folder for the CSVs and configs")
    ap.add_argument("--every", type=int, default=1, help="keep every K-th sample (default 1)")
    args = ap.parse_args(argv)
    for p in write_chambers(args.log, args.out, args.every):
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
