"""Every Python snippet of README.md and docs/*.md runs as written, in a fresh interpreter from
the repository root (as a reader pastes it); the few that need what a test machine has not (a
SLURM or Kubernetes cluster, a live feed) or that are fragments of a larger program are listed
in `NOT_RUN` with the reason, and are still parsed and their jaxacc imports resolved. Snippets
that compile and run a full-length simulation are `slow`."""

import ast
import importlib
import os
import re
import subprocess
import sys

import pytest
from helpers import ROOT

FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# (page, index of its python block) -> why it is not run
NOT_RUN = {
    ("cluster.md", 0): "needs a SLURM cluster (dask_jobqueue)",
    ("cluster.md", 1): "needs a Kubernetes cluster (dask_kubernetes)",
    ("monitor.md", 0): "a fragment: `feed` is the reader's live data source",
    ("system.md", 0): "a fragment: the names of the Component interface",
}
# full-length simulations: a compile and a run each (~1 min on 2 cores)
SLOW = {("api.md", 0), ("simulate.md", 0), ("system.md", 1)}


def blocks():
    out = []
    for page in PAGES:
        for i, m in enumerate(FENCE.finditer(page.read_text())):
            out.append((page.name, i, m.group(1)))
    return out


BLOCKS = blocks()


def _param(name, i, code):
    marks = [pytest.mark.slow] if (name, i) in SLOW else []
    return pytest.param(name, i, code, id=f"{name}-{i}", marks=marks)


def test_every_exception_names_a_block():
    found = {(n, i) for n, i, _ in BLOCKS}
    assert set(NOT_RUN) <= found and SLOW <= found, "NOT_RUN/SLOW name blocks that do not exist"


@pytest.mark.parametrize(
    "name, i, code", [_param(*b) for b in BLOCKS if (b[0], b[1]) not in NOT_RUN]
)
def test_snippet_runs(tmp_path, name, i, code):
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    # a fresh interpreter: what the reader has, not the test session's process settings
    env.pop("EQX_ON_ERROR", None)
    script = tmp_path / "snippet.py"
    script.write_text(code)
    r = subprocess.run(
        [sys.executable, str(script)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, f"{name} block {i}:\n{code}\n--- stderr:\n{r.stderr[-3000:]}"


@pytest.mark.parametrize("name, i, code", [b for b in BLOCKS if (b[0], b[1]) in NOT_RUN])
def test_snippet_not_run_still_parses_and_imports(name, i, code):
    tree = ast.parse(code)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module.split(".")[0] in ("jaxacc", "fitting"):
            mod = importlib.import_module(node.module)
            for alias in node.names:
                assert hasattr(mod, alias.name) or importlib.util.find_spec(
                    f"{node.module}.{alias.name}"
                ), f"{name} block {i}: from {node.module} import {alias.name}"


SHELL = re.compile(r"^```(?:bash|sh|shell|console)\n(.*?)^```", re.S | re.M)


def shell_commands():
    """Every `jaxacc ...` command of a shell block (continuation lines joined, `&&` chains
    split), with its page."""
    out = []
    for page in PAGES:
        for m in SHELL.finditer(page.read_text()):
            text = m.group(1).replace("\\\n", " ")
            for line in text.splitlines():
                line = line.split(" #")[0]
                for part in line.split("&&"):
                    part = part.strip()
                    if part.startswith("jaxacc "):
                        out.append((page.name, part))
    return out


@pytest.mark.parametrize("page, command", shell_commands())
def test_shell_command_is_a_valid_command_line(page, command):
    """Every jaxacc command on the pages parses (subcommand, option names, types), and the
    files it names exist in the repository. Running them all is the slow tests' and the
    experiments' job (full-length simulations, fits)."""
    import shlex

    from jaxacc.apps import cli

    argv = shlex.split(command)[1:]
    try:
        args = cli.parser().parse_args(argv)
    except SystemExit as e:
        pytest.fail(f"{page}: {command!r} does not parse (exit {e.code})")
    for name in ("config", "data"):
        paths = getattr(args, name, None) or []
        for path in [paths] if isinstance(paths, str) else paths:
            if not path.startswith(("cfg.", "runs/")):
                assert (ROOT / path).exists(), f"{page}: {command!r}: no file {path}"
