"""The example data of examples/ is what docs/measurement-csv.md says: valid measurement CSVs
of the columns and rows listed there, each fit for its config."""

import pytest
from helpers import ROOT

import jaxacc
from jaxacc.io.measurements import check_fittable, experiment, read_measurement

EXAMPLES = ROOT / "examples"


@pytest.mark.parametrize(
    "name, columns, rows",
    [
        ("rig_sine.csv", ["t", "q", "p_gas", "p_hyd", "x"], 5001),
        ("rig_valve.csv", ["t", "p_line", "p_gas", "p_hyd", "x"], 4001),
        ("monitor_leak.csv", ["t", "q", "p_hyd", "x"], 4801),
        ("fleet/unit_a.csv", ["t", "q", "p_hyd", "x"], 1801),  # docs/gallery.md
        ("fleet/unit_b.csv", ["t", "q", "p_hyd", "x"], 1801),
    ],
)
def test_example_csv_is_a_valid_measurement(name, columns, rows):
    path = EXAMPLES / "data" / name
    assert path.read_text().splitlines()[0].split(",") == columns
    m = read_measurement(path)
    assert len(m.t) == rows
    config = "start_080mm.toml" if name.startswith("rig") else None
    cfg = jaxacc.load_config(EXAMPLES / config if config else ROOT / "configs/piston_100mm.toml")
    check_fittable(m, cfg)
    experiment(cfg, m)  # becomes a simulation of the config


@pytest.mark.parametrize("name", ["pressure_step", "vertical", "end_stop"])
def test_gallery_configs_are_short_and_load(name):
    """docs/gallery.md: each case loads and lasts a few seconds of simulated time."""
    cfg = jaxacc.load_config(EXAMPLES / "gallery" / f"{name}.toml")
    assert float(cfg.settings.ts[-1]) <= 10.0
