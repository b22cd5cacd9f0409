"""Plots an engineer reads: axes in words with units, no offset exponents, pV loops with the
direction of travel and ideal-gas guides, monitor bands that stay positive (`jaxacc.io.plots`).
No image comparison: the drawn artists and the functions behind them are checked."""

import numpy as np
import pytest

from jaxacc.io import plots, units
from jaxacc.io.reference import GUIDE
from jaxacc.monitor.files import plot_monitor


def test_axis_label_is_a_physical_name_with_its_unit():
    assert plots.axis_label("friction.coulomb") == "Coulomb friction F_C [N]"
    assert plots.axis_label("gas.precharge_pressure") == "precharge pressure [MPa]"
    assert plots.axis_label("gas.model") == "gas model"  # no unit to show
    for key, (unit, *_) in GUIDE.items():
        label = plots.axis_label(key)
        assert key not in label, label  # never the raw dotted key
        if unit not in ("", "-") and " or " not in unit:
            assert label.endswith(f"[{units.PLOT.unit(unit)}]"), label
    assert plots.key_value("gas.precharge_pressure", 4e6) == "precharge pressure = 4 MPa"
    assert plots.key_value("geometry.piston_diameter", 0.08) == "piston diameter = 80 mm"
    # a swept pressure is drawn in the unit its label names
    _, (factor, offset) = plots.key_axis("gas.precharge_pressure")
    assert 5e6 * factor + offset == pytest.approx(5.0)


def test_guides_are_the_closed_form_isotherm_and_adiabat():
    v0, p0, gamma = 2e-3, 5e6, 1.4
    volume = np.linspace(0.8e-3, 2.2e-3, 15)
    iso, adi = plots.guide_curves(volume, v0, p0, gamma)
    np.testing.assert_allclose(iso * volume, p0 * v0, rtol=1e-13)
    np.testing.assert_allclose(adi * volume**gamma, p0 * v0**gamma, rtol=1e-13)
    # compressed below v0 the adiabat lies above the isotherm, expanded beyond it below
    assert np.all(adi[volume < v0] > iso[volume < v0])
    assert np.all(adi[volume > v0] < iso[volume > v0])


def test_arrows_point_along_the_direction_of_travel():
    # a loop traversed clockwise in (V, p): compression at high p, expansion at low p
    t = np.linspace(0.0, 2 * np.pi, 2001)
    v, p = 1.0 + 0.5 * np.cos(t), 5.0 - 2.0 * np.sin(t)
    pairs = plots.arrow_indices(v, p, n=6)
    assert len(pairs) == 6
    for i, j in pairs:
        assert j > i
        tangent = np.array([-0.5 * np.sin(t[i]), -2.0 * np.cos(t[i])])
        step = np.array([v[j] - v[i], p[j] - p[i]])
        assert step @ tangent > 0.9 * np.linalg.norm(step) * np.linalg.norm(tangent)


def test_pv_loop_draws_arrows_guides_and_unit_labels():
    fig, ax = plots.figure()
    t = np.linspace(0.0, 20.0, 501)
    volume = 1.5e-3 + 0.3e-3 * np.sin(t)
    pressure = 5e6 * (1.5e-3 / volume) ** 1.2
    plots.pv_loop(ax, volume, pressure)
    assert ax.get_xlabel() == "gas volume [L]"
    assert ax.get_ylabel() == "gas pressure [MPa]"
    arrows = [a for a in ax.texts if getattr(a, "arrow_patch", None) is not None]
    assert len(arrows) == 6
    names = [line.get_label() for line in ax.get_lines()]
    assert any("isotherm" in n for n in names) and any("adiabat" in n for n in names)
    # both guides pass through the start point (in display units)
    for line in ax.get_lines()[1:3]:
        x, y = line.get_data()
        assert np.interp(1.5, x, y) == pytest.approx(5.0, rel=2e-3)


def test_positive_band_of_a_lognormal_estimate():
    median, sd_log = 4.0e6, 0.6  # a wide estimate: the linear band would reach -3.2 MPa
    lo, hi = plots.positive_band(median, median * sd_log)
    assert 0 < lo < median < hi
    # it is the lognormal's own +-3 sigma band: 99.73 % of its draws lie inside
    draws = median * np.exp(sd_log * np.random.default_rng(0).standard_normal(200_000))
    assert np.mean((draws > lo) & (draws < hi)) == pytest.approx(0.9973, abs=1e-3)
    # a narrow estimate: the linear band to first order
    lo, hi = plots.positive_band(5.0, 0.005)
    assert (lo, hi) == pytest.approx((4.985, 5.015), abs=1e-4)
    assert np.all(np.isnan(plots.positive_band(np.array([0.0, -1.0]), np.array([1.0, 1.0]))))


def test_monitor_png_bands_stay_positive(tmp_path, monkeypatch):
    n = 50
    t = np.linspace(0.0, 10.0, n)
    cols = {"t": t}
    for key, value in (
        ("precharge_equivalent", 5e6),
        ("coulomb", 150.0),
        ("static", 200.0),
        ("thermal_time_constant", 3.0),
        ("gas_mass_rate", -1e-6),
    ):
        cols[key] = np.full(n, value)
        cols[key + "_std"] = np.full(n, 0.5 * abs(value))  # +-3 std would cross zero
    captured = {}
    monkeypatch.setattr(plots, "save", lambda fig, path, dpi: captured.setdefault("fig", fig))
    plot_monitor(tmp_path / "monitor.png", cols, [], 4.75e6, {}, "test")
    axes = captured["fig"].axes
    for ax in axes[:3]:  # the positive quantities
        for band in ax.collections:
            assert band.get_paths()[0].vertices[:, 1].min() > 0
    assert min(axes[3].collections[0].get_paths()[0].vertices[:, 1]) < 0  # a rate may be < 0
    for ax in axes:
        assert "[" in ax.get_ylabel() and "_" not in ax.get_ylabel(), ax.get_ylabel()
    assert axes[-1].get_xlabel() == "time [s]"


def test_saved_axes_show_no_offset_or_multiplier(tmp_path):
    fig, ax = plots.figure()
    ax.plot([5_000_000.0, 5_000_001.0], [1e-7, 2e-7])  # matplotlib would write +5e6 and 1e-7
    plots.save(fig, tmp_path / "x.png")
    for axis in (ax.xaxis, ax.yaxis):
        fmt = axis.get_major_formatter()
        assert fmt.get_offset() == ""
        assert not fmt._useOffset and not fmt._scientific
