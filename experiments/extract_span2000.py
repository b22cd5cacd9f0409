"""Regenerate `jaxacc/data/nitrogen_span2000.json` from CoolProp's nitrogen fluid file.

The Span et al. (2000) reference equation of state for nitrogen is a reduced Helmholtz energy
alpha(delta, tau) = alpha0 + alphar with delta = rho/rho_c, tau = T_c/T. This script copies, from
the EOS record of CoolProp's fluid file, exactly what `jaxacc.physics.span2000` needs to evaluate
it: the reducing state, the molar mass, the molar gas constant, and the ideal-gas (alpha0) and
residual (alphar) term lists, kept in CoolProp's own term format (the loader maps each "type").

CoolProp is a development dependency only; the package reads the JSON, never CoolProp.

Usage: python experiments/extract_span2000.py [output path]
"""

import json
import pathlib
import sys

import CoolProp
import CoolProp.CoolProp as CP

DEFAULT_OUT = (
    pathlib.Path(__file__).resolve().parents[1] / "jaxacc" / "data" / "nitrogen_span2000.json"
)

SOURCE = (
    "R. Span, E. W. Lemmon, R. T. Jacobsen, W. Wagner, A. Yokozeki, 'A Reference Equation of State "
    "for the Thermodynamic Properties of Nitrogen for Temperatures from 63.151 to 1000 K and "
    "Pressures to 2200 MPa', J. Phys. Chem. Ref. Data 29, 1361 (2000); "
    f"coefficients extracted from CoolProp {CoolProp.__version__} fluid file "
    "(get_fluid_param_string('Nitrogen', 'JSON')[0]['EOS'][0]) by experiments/extract_span2000.py"
)

# Keys of the term records that the Helmholtz function needs (units strings etc. are dropped).
_TERM_KEYS = {
    "IdealGasHelmholtzLead": ("a1", "a2"),
    "IdealGasHelmholtzLogTau": ("a",),
    "IdealGasHelmholtzPower": ("n", "t"),
    "IdealGasHelmholtzPlanckEinsteinFunctionT": ("n", "v", "Tcrit"),
    "ResidualHelmholtzPower": ("n", "d", "t", "l"),
    "ResidualHelmholtzGaussian": ("n", "d", "t", "eta", "epsilon", "beta", "gamma"),
}


def _terms(records):
    out = []
    for rec in records:
        kind = rec["type"]
        if kind not in _TERM_KEYS:
            raise ValueError(f"term type {kind!r} is not supported by jaxacc.physics.span2000")
        out.append({"type": kind, **{k: rec[k] for k in _TERM_KEYS[kind]}})
    return out


def extract():
    """The dict written to the JSON file."""
    eos = json.loads(CP.get_fluid_param_string("Nitrogen", "JSON"))[0]["EOS"][0]
    assert eos["BibTeX_EOS"] == "Span-JPCRD-2000", eos["BibTeX_EOS"]
    red = eos["STATES"]["reducing"]
    assert red["T_units"] == "K" and red["rhomolar_units"] == "mol/m^3"
    assert eos["molar_mass_units"] == "kg/mol" and eos["gas_constant_units"] == "J/mol/K"
    for rec in eos["alpha0"]:
        if rec["type"] == "IdealGasHelmholtzPlanckEinsteinFunctionT":
            assert rec.get("Tcrit_units", "K") == "K"
    return {
        "source": SOURCE,
        "fluid": "Nitrogen",
        "BibTeX_EOS": eos["BibTeX_EOS"],
        "coolprop_version": CoolProp.__version__,
        "T_c": red["T"],
        "T_c_units": "K",
        "rhomolar_c": red["rhomolar"],
        "rhomolar_c_units": "mol/m^3",
        "molar_mass": eos["molar_mass"],
        "molar_mass_units": "kg/mol",
        "gas_constant": eos["gas_constant"],
        "gas_constant_units": "J/mol/K",
        "alpha0": _terms(eos["alpha0"]),
        "alphar": _terms(eos["alphar"]),
    }


def main(argv):
    out = pathlib.Path(argv[1]) if len(argv) > 1 else DEFAULT_OUT
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(extract(), indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv)
