"""What a run leaves in its `--out` folder while it works: a lock, and one file per finished chunk.

`OutLock`: `DIR/.jaxacc.lock` holds the host and pid of the run writing into DIR; a second run
into DIR refuses with one line naming that process. A lock whose process is gone (killed,
crashed) on this host is stale and is taken over.

`Checkpoint`: `DIR/checkpoint/run.json` holds the fingerprint of the run (config, sample count,
seed, block: what fixes the results), and `chunk_<lo>_<hi>.npz` the results of rows `lo:hi`,
written atomically (temporary file, then rename) as chunks finish, in row order. Each write is
the new chunk only, so the bytes written grow with the work done, not with the work so far. A
resumed run reads the files that cover rows `0:done` without a gap and goes on from `done`
(with any chunk size: chunks start on block boundaries); a run without `resume` starts afresh.
"""

import json
import os
import socket
from pathlib import Path

import numpy as np

from ..errors import ConfigError, LockError


class OutLock:
    """Context manager: hold `DIR/.jaxacc.lock` for the duration of a run."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / ".jaxacc.lock"
        self.held = False

    def _owner(self):
        try:
            host, pid = self.path.read_text().split()
            return host, int(pid)
        except (OSError, ValueError):
            return None  # unreadable or half-written: treated as stale

    @staticmethod
    def _alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def __enter__(self):
        self.folder.mkdir(parents=True, exist_ok=True)
        me = f"{socket.gethostname()} {os.getpid()}\n"
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self._owner()
                if owner is not None and (
                    owner[0] != socket.gethostname() or self._alive(owner[1])
                ):
                    raise LockError(
                        f"{self.folder}: in use by another jaxacc run (pid {owner[1]} on "
                        f"{owner[0]}); wait for it, or remove {self.path} if it is gone"
                    ) from None
                self.path.unlink(missing_ok=True)  # stale: its process is gone
                continue
            with os.fdopen(fd, "w") as f:
                f.write(me)
            self.held = True
            return self
        raise LockError(f"{self.folder}: could not take {self.path} (another run races for it)")

    def __exit__(self, *exc):
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False
        return False


class Checkpoint:
    """Per-chunk result files under `folder` for the run with `fingerprint` (a dict)."""

    def __init__(self, folder, fingerprint, resume):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        meta = self.folder / "run.json"
        text = json.dumps(fingerprint, sort_keys=True, default=str)
        if resume and meta.exists():
            if meta.read_text() != text:
                raise ConfigError(
                    f"{self.folder}: checkpoint of a different run (config, samples, seed, "
                    "values or block differ); remove it or drop --resume"
                )
        else:
            for p in self._files():
                p.unlink()
            tmp = meta.with_suffix(".tmp")
            tmp.write_text(text)
            os.replace(tmp, meta)

    def _files(self):
        return sorted(self.folder.glob("chunk_*.npz"))

    def finished(self):
        """`[(lo, hi, path)]` of the chunks that cover rows `0:done` without a gap."""
        spans = {}
        for p in self._files():
            _, lo, hi = p.stem.split("_")
            spans[int(lo)] = (int(hi), p)
        out, done = [], 0
        while done in spans:
            hi, p = spans[done]
            out.append((done, hi, p))
            done = hi
        return out

    def write(self, lo, hi, arrays):
        """Store the arrays of rows `lo:hi` (compressed; atomic)."""
        path = self.folder / f"chunk_{lo:012d}_{hi:012d}.npz"
        tmp = self.folder / f"tmp_{lo:012d}.npz"
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, path)

    @staticmethod
    def read(path):
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
