"""The install is reproducible (CONTRIBUTING.md "Versions"): constraints.txt locks every package
that pyproject.toml asks for, the locked versions satisfy the declared ranges, and each lower
bound of the core dependencies is a version that was actually run (the locked one)."""

import tomllib

import pytest
from helpers import ROOT
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version


def _locked():
    out = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not pinned with =="
            out[canonicalize_name(name)] = Version(version)
    return out


def _requirements():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    groups = {"dependencies": project["dependencies"], **project["optional-dependencies"]}
    return [(group, Requirement(r)) for group, reqs in groups.items() for r in reqs]


@pytest.mark.parametrize("group, req", _requirements(), ids=lambda x: str(x))
def test_every_requirement_is_locked_within_its_range(group, req):
    locked = _locked()
    name = canonicalize_name(req.name)
    assert name in locked, f"{req.name} ({group}) is not in constraints.txt"
    assert req.specifier.contains(locked[name]), f"{req.name}: {locked[name]} not in {req}"


def test_core_lower_bounds_are_the_tested_versions():
    locked = _locked()
    for group, req in _requirements():
        if group != "dependencies":
            continue
        lows = [Version(s.version) for s in req.specifier if s.operator == ">="]
        assert lows == [locked[canonicalize_name(req.name)]], f"{req}: lower bound is not tested"
