"""`jaxacc --version`, and help texts that show each option's default."""

import pytest

from jaxacc.apps import cli


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith("jaxacc ") and out.split()[1][0].isdigit() or "unknown" in out


@pytest.mark.parametrize(
    "command, shown, not_shown",
    [
        ("size", ["(default: 10.0)", "(default: 0.001)"], ["default: None"]),
        ("fit", ["(default: 30)", "(default: 0)", "(default: 16)"], ["default: None"]),
        ("montecarlo", ["(default: 256)"], ["default: False", "default: None"]),
    ],
)
def test_help_shows_defaults(capsys, command, shown, not_shown):
    with pytest.raises(SystemExit):
        cli.main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    for s in shown:
        assert s in text, (command, s)
    for s in not_shown:
        assert s not in text, (command, s)
