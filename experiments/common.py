"""What every experiment shares: the process set-up, the machine line and the results file.

Run a script as `python experiments/NAME.py ...`: Python puts `experiments/` on the path, so
`from common import ...` needs no path tricks. Each script

    from common import begin, write_results
    machine = begin()            # the CLI's process settings (before equinox), prints the machine
    ...
    write_results("NAME", args, machine, {"figure": value, ...})

writes `experiments/results/NAME.json` (arguments, machine, git revision, figures), and the docs
quote those files, not hand-copied printouts.
"""

import json
import os
import platform
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
# the environment as the script started, before `begin` adds its settings (XLA_FLAGS): a child
# process of another checkout (a baseline) makes its own
START_ENV = dict(os.environ)


def begin():
    """Make the `jaxacc` command's process settings (float64, the compilation cache,
    EQX_ON_ERROR=nan, single-kernel loops and the classic emitter on the CPU:
    `jaxacc.configure_process`) and print the
    machine line. Call before anything imports equinox. Returns the machine line."""
    from jaxacc.setup import configure_process

    configure_process()
    line = machine()
    print(f"machine: {line}", flush=True)
    return line


def machine():
    """CPU model, cores, load average and the versions that matter, one line."""
    import diffrax
    import jax
    import numpy as np

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    from jaxacc.setup import SMALL_LOOP_OPTION

    flags = os.environ.get("XLA_FLAGS", "")
    # spelled out, not `setup.FUSION_EMITTERS_OPTION`: a baseline checkout may predate it
    return (
        f"{cpu}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; python "
        f"{platform.python_version()}, numpy {np.__version__}, jax {jax.__version__} "
        f"({jax.default_backend()}), diffrax {diffrax.__version__}; single-kernel loops: "
        f"{SMALL_LOOP_OPTION in flags}; classic emitter: "
        f"{'xla_cpu_use_fusion_emitters=false' in flags}"
    )


def git_revision():
    """The checkout's commit (with `+dirty` when the tree has changes), or None outside git."""
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
    except OSError:
        return None
    if rev.returncode != 0:
        return None
    return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def write_results(name, args, machine_line, figures, results_dir=None):
    """Write `experiments/results/<name>.json`: the script's arguments (an argparse namespace or
    a dict), the machine line, the git revision, the UTC time and `figures` (JSON-able). Returns
    the path."""
    out = Path(results_dir or RESULTS)
    out.mkdir(parents=True, exist_ok=True)
    record = {
        "experiment": name,
        "arguments": vars(args) if hasattr(args, "__dict__") else dict(args or {}),
        "machine": machine_line,
        "revision": git_revision(),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "figures": figures,
    }
    path = out / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2, default=_plain) + "\n")
    tmp.replace(path)
    print(f"wrote {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")
    return path


def _plain(value):
    """JSON for numpy scalars and arrays, paths and anything else with a plain form."""
    if hasattr(value, "tolist"):
        return value.tolist()
    return str(value)
