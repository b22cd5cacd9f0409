"""Scale-out on Dask (docs/cluster.md): a LocalCluster of 2 workers writes the same bytes as the
in-process run, also when a worker is killed (SIGKILL) mid-run; a scheduler and a worker started
with the `dask` command serve `--scheduler`; a client killed mid-run resumes to the same files;
a run that loses its cluster stops with one line; the `--out` lock.

All runs share one compiled program per process (3 s at 20 Hz, block 4), so each worker
process compiles once (the persistent cache in JAXACC_CACHE_DIR saves the XLA part)."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import distributed  # the [test] extra
import pytest
from helpers import CONFIGS, ROOT

import jaxacc
from jaxacc.apps import cli
from jaxacc.errors import LockError
from jaxacc.studies import cluster, montecarlo, sweep
from jaxacc.studies.checkpoint import OutLock

N, SEED, BLOCK, CHUNK = 32, 3, 4, 4  # 8 chunks: enough in flight to kill a worker mid-run
MC_FILES = ("samples.csv", "bands.csv")
SWEEP_FILES = ("sweep.csv", "sweep_p_gas_max.png", "sweep_cycle_efficiency.png")
SETS = ["geometry.piston_diameter=0.09,0.1", "friction.coulomb=150,170"]


def _said(capsys):
    """The CLI's stderr lines, its compile line (progress, not an error) left out."""
    lines = capsys.readouterr().err.splitlines()
    return [
        ln for ln in lines if ln.startswith("jaxacc") and not ln.startswith("jaxacc: compiling")
    ]


@pytest.fixture(scope="module")
def short_toml(tmp_path_factory):
    """configs/piston_100mm.toml over 3 s at 20 Hz (the settings of tests/test_montecarlo.py)."""
    text = (CONFIGS / "piston_100mm.toml").read_text()
    text = text.replace("duration = 62.5", "duration = 3.0")
    text = text.replace("sample_rate = 100.0", "sample_rate = 20.0")
    text = text.replace("atol = 1.0e-9", "atol = 1.0e-9\nmax_steps = 2000")
    path = tmp_path_factory.mktemp("cluster_cfg") / "short_100mm.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def cfg(short_toml):
    return jaxacc.load_config(short_toml)


def _mc(cfg, out, **kw):
    kw = dict(seed=SEED, chunk=CHUNK, block=BLOCK, progress=False, sensitivity=False) | kw
    return montecarlo.run(cfg, N, out=out, plots=False, **kw)


def _read(out, names):
    return {f: (Path(out) / f).read_bytes() for f in names}


@pytest.fixture(scope="module")
def mc_reference(cfg, tmp_path_factory):
    """The in-process Monte Carlo files."""
    mc = tmp_path_factory.mktemp("mc_ref")
    _mc(cfg, mc)
    return _read(mc, MC_FILES)


@pytest.fixture(scope="module")
def reference(mc_reference, short_toml, tmp_path_factory):
    """The in-process files: Monte Carlo and (through the command) a sweep."""
    sw = tmp_path_factory.mktemp("sweep_ref")
    sets = [a for s in SETS for a in ("--set", s)]
    assert cli.main(["sweep", str(short_toml), *sets, "--out", str(sw)]) == 0
    return dict(mc=mc_reference, sweep=_read(sw, SWEEP_FILES))


@pytest.fixture(scope="module")
def local_client():
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as lc,
        distributed.Client(lc) as client,
    ):
        yield client


@pytest.mark.slow
def test_local_cluster_gives_the_in_process_bytes(cfg, reference, local_client, tmp_path):
    _mc(cfg, tmp_path / "mc", client=local_client)
    assert _read(tmp_path / "mc", MC_FILES) == reference["mc"]
    values = sweep.parse_sets(SETS, cfg)
    sweep.run(cfg, values, tmp_path / "sw", progress=False, plots=False, client=local_client)
    assert _read(tmp_path / "sw", ["sweep.csv"]) == {"sweep.csv": reference["sweep"]["sweep.csv"]}


def _slow_down(seconds):
    """Run on a worker: sleep before each chunk (same results), so that a chunk is surely in
    flight when the test kills its worker."""
    import time

    from jaxacc.studies import cluster

    real = cluster._worker_batch

    class Slow:
        def __init__(self, batch):
            self.batch = batch

        def run_chunk(self, part):
            time.sleep(seconds)
            return self.batch.run_chunk(part)

    def slow(blob):
        batch, trajectories = real(blob)
        return Slow(batch), trajectories

    cluster._worker_batch = slow


def test_worker_killed_mid_run_gives_the_same_bytes(cfg, mc_reference, local_client, tmp_path):
    """Once the first chunk is back, SIGKILL a worker that is running a chunk: Dask reruns that
    chunk elsewhere (and the worker's nanny starts a new worker process). In the default suite:
    the capability users rely on at scale (each worker compiles once, from the cache)."""
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    local_client.run(_slow_down, 1.0)
    pids = local_client.run(os.getpid)
    killed = []
    real = montecarlo.chunk_results

    def killing(*args, **kw):
        for i, item in enumerate(real(*args, **kw)):
            if i == 0:
                busy = [w for w, keys in local_client.processing().items() if keys]
                assert busy, "no chunk in flight to lose"
                os.kill(pids[busy[0]], signal.SIGKILL)
                killed.append(pids[busy[0]])
            yield item

    montecarlo.chunk_results = killing
    try:
        _mc(cfg, tmp_path, client=local_client)
    finally:
        montecarlo.chunk_results = real
    assert killed and killed[0] not in local_client.run(os.getpid).values()
    assert _read(tmp_path, MC_FILES) == mc_reference


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """`dask scheduler` and one `dask worker` on 127.0.0.1, as a user would start them."""
    folder = tmp_path_factory.mktemp("dask")
    sched_file = folder / "scheduler.json"
    dask = Path(sys.executable).with_name("dask")
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    common = dict(env=env, cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [
        subprocess.Popen(
            [
                str(dask),
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sched_file),
            ],
            **common,
        )
    ]
    try:
        for _ in range(600):
            if sched_file.exists():
                break
            time.sleep(0.1)
        procs.append(
            subprocess.Popen(
                [
                    str(dask),
                    "worker",
                    "--scheduler-file",
                    str(sched_file),
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                ],
                **common,
            )
        )
        import json

        address = json.loads(sched_file.read_text())["address"]
        with distributed.Client(address, timeout=60) as c:
            c.wait_for_workers(1, timeout=120)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(timeout=30)


@pytest.mark.slow
def test_scheduler_serves_the_sweep_command(short_toml, reference, dask_cluster, tmp_path):
    sets = [a for s in SETS for a in ("--set", s)]
    rc = cli.main(
        ["sweep", str(short_toml), *sets, "--out", str(tmp_path), "--scheduler", dask_cluster]
    )
    assert rc == 0 and _read(tmp_path, SWEEP_FILES) == reference["sweep"]


@pytest.mark.slow
def test_client_killed_then_resumed_gives_the_same_bytes(
    cfg, short_toml, reference, dask_cluster, tmp_path
):
    """A client process on the `dask` cluster is killed (SIGKILL) once its first chunk is
    checkpointed; its lock is stale, and `resume=True` finishes with the same files."""
    script = f"""
import jaxacc
from jaxacc.studies import montecarlo
jaxacc.setup.configure_process()  # what the jaxacc command does at start-up
cfg = jaxacc.load_config({str(short_toml)!r})
montecarlo.run(cfg, {N}, seed={SEED}, out={str(tmp_path)!r}, chunk={CHUNK}, block={BLOCK},
               progress=False, sensitivity=False, plots=False, scheduler={dask_cluster!r})
"""
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    client = subprocess.Popen([sys.executable, "-c", script], env=env, cwd=ROOT)
    ck = tmp_path / "checkpoint"
    try:
        for _ in range(3000):
            if list(ck.glob("chunk_*.npz")) or client.poll() is not None:
                break
            time.sleep(0.1)
        client.send_signal(signal.SIGKILL)
    finally:
        client.wait(timeout=60)
    assert client.returncode == -signal.SIGKILL, "the client finished before it was killed"
    assert (tmp_path / ".jaxacc.lock").exists() and not (tmp_path / "samples.csv").exists()
    done = len(list(ck.glob("chunk_*.npz")))
    assert 0 < done < N // CHUNK
    _mc(cfg, tmp_path, resume=True, scheduler=dask_cluster)
    assert _read(tmp_path, MC_FILES) == reference["mc"]
    assert not (tmp_path / ".jaxacc.lock").exists()


def test_no_worker_left_is_one_line_and_resumable(short_toml, tmp_path, capsys, monkeypatch):
    """A scheduler without workers: the command gives up after `NO_WORKER_TIMEOUT` with exit 1,
    one line, and the checkpoint folder of a run that can be resumed."""
    monkeypatch.setattr(cluster, "NO_WORKER_TIMEOUT", 1.0)
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None) as lc:
        rc = cli.main(
            [
                "montecarlo",
                str(short_toml),
                "--samples",
                "8",
                "--chunk",
                "4",
                "--out",
                str(tmp_path),
                "--scheduler",
                lc.scheduler_address,
            ]
        )
    said = _said(capsys)
    assert rc == 1 and len(said) == 1 and "no Dask worker" in said[0]
    assert (tmp_path / "checkpoint" / "run.json").exists()
    assert not (tmp_path / ".jaxacc.lock").exists()


def test_out_folder_lock(short_toml, tmp_path, capsys):
    """A second run into a folder in use refuses in one line (exit 2, nothing written); a lock
    left by a process that is gone is taken over."""
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / ".jaxacc.lock").write_text(f"{os.uname().nodename} {holder.pid}\n")
        rc = cli.main(["sweep", str(short_toml), "--set", SETS[0], "--out", str(tmp_path)])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and f"pid {holder.pid}" in err
        assert sorted(p.name for p in tmp_path.iterdir()) == [".jaxacc.lock"]
        with pytest.raises(LockError, match="in use"), OutLock(tmp_path):
            pass
    finally:
        holder.kill()
        holder.wait()
    with OutLock(tmp_path) as lock:  # the holder is gone: stale, taken over
        assert lock.path.read_text().split()[1] == str(os.getpid())
    assert not (tmp_path / ".jaxacc.lock").exists()


def test_workers_option_starts_and_stops_a_local_cluster():
    """`--workers N`: a LocalCluster of N single-threaded worker processes, closed afterwards."""
    guard = cluster._client(2, None, None)
    with guard as c:
        c.wait_for_workers(2, timeout=120)
        assert sorted(c.nthreads().values()) == [1, 1]
        lc = guard.own[-1]
        assert isinstance(lc, distributed.LocalCluster)
    assert lc.status.name == "closed" and c.status == "closed"


def test_scheduler_gone_is_one_line_and_resumable(short_toml, tmp_path, capsys, monkeypatch):
    """The scheduler stops while the command waits on it: exit 1, one line, checkpoint kept."""
    import dask

    monkeypatch.setattr(cluster, "NO_WORKER_TIMEOUT", 600.0)
    lc = distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None)
    stop = threading.Timer(3.0, lc.close)
    real = cluster._on_dask

    def connected(*args):  # the clock starts once the client is connected (a loaded machine)
        stop.start()
        yield from real(*args)

    monkeypatch.setattr(cluster, "_on_dask", connected)
    try:
        with dask.config.set({"distributed.comm.timeouts.connect": "5s"}):
            rc = cli.main(
                [
                    "montecarlo",
                    str(short_toml),
                    "--samples",
                    "8",
                    "--chunk",
                    "4",
                    "--out",
                    str(tmp_path),
                    "--scheduler",
                    lc.scheduler_address,
                ]
            )
    finally:
        stop.cancel()
        lc.close()
    said = _said(capsys)
    assert rc == 1 and len(said) == 1 and "lost the Dask scheduler" in said[0], said
    assert (tmp_path / "checkpoint" / "run.json").exists()
    assert not (tmp_path / ".jaxacc.lock").exists()


def test_sweep_resume_recomputes_only_missing_chunks(cfg, tmp_path):
    """`sweep --resume` after a run lost its last chunk: the checkpointed chunk is read, not
    rewritten, and the files equal those of an uninterrupted run."""
    values = sweep.parse_sets(
        ["geometry.piston_diameter=0.09,0.1", "friction.coulomb=150,160,170,180"], cfg
    )
    kw = dict(chunk=4, block=4, progress=False, plots=False)
    sweep.run(cfg, values, tmp_path / "ref", **kw)
    out = tmp_path / "run"
    sweep.run(cfg, values, out, **kw)
    first, last = sorted((out / "checkpoint").glob("chunk_*.npz"))
    stamp = first.stat().st_mtime_ns
    last.unlink()  # as if killed before its chunk was written
    (out / "sweep.csv").unlink()
    sweep.run(cfg, values, out, resume=True, **kw)
    assert first.stat().st_mtime_ns == stamp and last.exists()
    assert (out / "sweep.csv").read_bytes() == (tmp_path / "ref" / "sweep.csv").read_bytes()


@pytest.fixture
def http_server():
    """An HTTP server on 127.0.0.1 (answers TCP, never speaks Dask): its tcp:// address."""
    import http.server

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()
    srv.server_close()


def test_not_a_dask_scheduler_is_one_line_exit_1(
    short_toml, tmp_path, capsys, http_server, monkeypatch
):
    """`--scheduler` at a port that answers TCP but is no Dask scheduler (distributed.Client
    would wait forever): exit 1 within the handshake timeout (20 s; 2 s here), one line,
    nothing written."""
    monkeypatch.setattr(cluster, "HANDSHAKE_TIMEOUT", 2.0)
    out = tmp_path / "out"
    start = time.monotonic()
    rc = cli.main(["sweep", str(short_toml), "--set", SETS[0], "--out", str(out), "--scheduler",
                   http_server])  # fmt: skip
    assert time.monotonic() - start < cluster.HANDSHAKE_TIMEOUT + 10.0
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and f"not a Dask scheduler at {http_server}" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("address", ["not a url!!", "tcp://127.0.0.1:port", "ftp://host:1"])
def test_bad_scheduler_address_is_one_line_exit_2(short_toml, tmp_path, capsys, address):
    out = tmp_path / "out"
    rc = cli.main(["montecarlo", str(short_toml), "--samples", "4", "--out", str(out),
                   "--scheduler", address])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and repr(address) in err[0], err
    assert not out.exists()


def test_damaged_chunk_is_named_and_recomputed(cfg, tmp_path, capsys):
    """A chunk truncated after it was written (a copy cut short, a full disk): `--resume`
    names it, computes it again and gives the files of an uninterrupted run."""
    values = sweep.parse_sets(
        ["geometry.piston_diameter=0.09,0.1", "friction.coulomb=150,160,170,180"], cfg
    )  # the compiled program of the test above
    kw = dict(chunk=4, block=4, progress=False, plots=False)
    sweep.run(cfg, values, tmp_path, **kw)
    ref = (tmp_path / "sweep.csv").read_bytes()
    first, second = sorted((tmp_path / "checkpoint").glob("chunk_*.npz"))
    second.write_bytes(second.read_bytes()[:100])  # BadZipFile if read as it is
    (tmp_path / "sweep.csv").unlink()
    capsys.readouterr()
    sweep.run(cfg, values, tmp_path, resume=True, **kw)
    err = capsys.readouterr().err
    assert f"checkpoint chunk {second} (rows 4:8) is damaged (checksum mismatch)" in err
    assert (tmp_path / "sweep.csv").read_bytes() == ref
    assert len(list((tmp_path / "checkpoint").glob("chunk_*.npz"))) == 2
