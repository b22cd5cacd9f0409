"""Reading numeric CSV tables (input time series, rig measurements) with row/column errors."""

import csv
import math
from pathlib import Path

import numpy as np

from ..errors import DataError


def read_table(path, allowed, required=("t",), need_one_of=()):
    """Read a CSV with a header row into `{column: float64 array}`.

    Every column must be in `allowed` (SI names, no units), `required` columns must be present,
    and at least one of `need_one_of` when given. Values must be finite numbers and `t` strictly
    increasing. Rows are numbered as in a text editor (the header is row 1).
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:  # a BOM is accepted
            rows = list(csv.reader(f))
    except OSError as e:
        raise DataError(f"{path}: cannot read: {e.strerror}") from None
    except (UnicodeDecodeError, csv.Error) as e:
        raise DataError(f"{path}: not a readable CSV text file ({e})") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if len(rows) < 3:
        raise DataError(f"{path}: needs a header row and at least two data rows")
    header = [h.strip() for h in rows[0]]
    for name in header:
        if name not in allowed:
            raise DataError(
                f"{path}: row 1: unknown column {name!r} (allowed: {', '.join(allowed)}; "
                "values in SI units, no unit suffixes)"
            )
    if len(set(header)) != len(header):
        raise DataError(f"{path}: row 1: a column name appears twice")
    for name in required:
        if name not in header:
            raise DataError(f"{path}: missing column {name!r}")
    if need_one_of and not any(n in header for n in need_one_of):
        raise DataError(f"{path}: needs one of the columns {', '.join(need_one_of)}")
    data = np.empty((len(rows) - 1, len(header)))
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise DataError(f"{path}: row {i}: {len(row)} values for {len(header)} columns")
        for j, cell in enumerate(row):
            try:
                value = float(cell)
            except ValueError:
                raise DataError(
                    f"{path}: row {i}, column {header[j]!r}: {cell.strip()!r} is not a number"
                ) from None
            if not math.isfinite(value):
                raise DataError(f"{path}: row {i}, column {header[j]!r}: value is not finite")
            data[i - 2, j] = value
    table = {name: data[:, j] for j, name in enumerate(header)}
    t = table["t"]
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        i = int(bad[0]) + 3
        raise DataError(f"{path}: row {i}, column 't': time is not strictly increasing")
    return table


INPUT_COLUMNS = ("q", "p_line")  # flow into the port [m^3/s] or line pressure [Pa]


def read_input_table(path, outputs=()):
    """A time series that drives the accumulator: `t`, one input column (`q` or `p_line`), an
    optional `T_amb` [K] and the measured `outputs` columns. Returns `(table, quantity)` with
    quantity "flow" or "pressure". Used for CSV inputs of a config and for rig measurements;
    `T_amb` and measured pressures must be positive (absolute SI values)."""
    path = Path(path)
    table = read_table(
        path, allowed=("t", *INPUT_COLUMNS, "T_amb", *outputs), need_one_of=INPUT_COLUMNS
    )
    if all(n in table for n in INPUT_COLUMNS):
        raise DataError(f"{path}: row 1: give either column 'q' or 'p_line', not both")
    for name in ("p_gas", "p_hyd", "T_amb"):
        if name in table:
            bad = np.nonzero(table[name] <= 0)[0]
            if bad.size:
                unit = "kelvin" if name == "T_amb" else "pascal (absolute)"
                raise DataError(
                    f"{path}: row {int(bad[0]) + 2}, column {name!r}: {table[name][bad[0]]:g} is "
                    f"not a positive {unit} value (SI units expected)"
                )
    return table, "flow" if "q" in table else "pressure"


def read_position_table(path):
    """The prescribed piston position of a gas spring (`[input] kind = "position"`,
    docs/simulate.md): columns `t` [s], `x` [m], an optional `T_amb` [K] (positive)."""
    path = Path(path)
    table = read_table(path, allowed=("t", "x", "T_amb"), required=("t", "x"))
    if "T_amb" in table:
        bad = np.nonzero(table["T_amb"] <= 0)[0]
        if bad.size:
            raise DataError(
                f"{path}: row {int(bad[0]) + 2}, column 'T_amb': {table['T_amb'][bad[0]]:g} is "
                "not a positive kelvin value (SI units expected)"
            )
    return table
