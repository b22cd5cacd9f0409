"""docs/config-reference.md is generated from the schema and matches it."""

from helpers import ROOT

from jaxacc.io import reference, schema


def test_reference_page_matches_the_schema():
    page = (ROOT / "docs" / "config-reference.md").read_text()
    assert page == reference.render(), (
        "docs/config-reference.md is stale: python -m jaxacc.io.reference > "
        "docs/config-reference.md"
    )


def test_every_key_is_documented():
    assert reference.missing() == []
    page = reference.render()
    for table, names in schema.SCHEMA.items():
        for name, spec in names.items():
            row = next(r for r in page.splitlines() if r.startswith(f"| `{table}.{name}` |"))
            unit = row.split("|")[2].strip()
            assert unit, f"{table}.{name}: no unit"
            if spec.default is schema.REQ:
                assert "**required**" in row
