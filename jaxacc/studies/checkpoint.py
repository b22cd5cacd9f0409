"""What a run leaves in its `--out` folder while it works: a lock, and one file per finished chunk.

`OutLock`: `DIR/.jaxacc.lock` holds the host and pid of the run writing into DIR; a second run
into DIR refuses with one line naming that process. A lock whose process is gone (killed,
crashed) on this host is stale and is taken over.

`Checkpoint`: `DIR/checkpoint/run.json` holds the fingerprint of the run (config, sample count,
seed, block: what fixes the results), and `chunk_<lo>_<hi>_<sha>.npz` the results of rows `lo:hi`,
written atomically (temporary file, then rename) as chunks finish, in row order; `<sha>` is the
start of the SHA-256 of the file, so a chunk damaged later (a truncated copy, a full disk) is
recognised on `--resume`, named, and computed again. Each write is
the new chunk only, so the bytes written grow with the work done, not with the work so far. A
resumed run reads the files that cover rows `0:done` without a gap and goes on from `done`
(with any chunk size: chunks start on block boundaries); a run without `resume` starts afresh.
"""

import hashlib
import json
import os
import socket
import sys
from pathlib import Path

import numpy as np

from ..errors import ConfigError, LockError
from ..io.outputs import replacing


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
            with replacing(meta) as tmp:
                Path(tmp).write_text(text)

    def _files(self):
        return sorted(self.folder.glob("chunk_*.npz"))

    def finished(self):
        """`[(lo, hi, path)]` of the chunks that cover rows `0:done` without a gap. A chunk
        whose bytes do not match the checksum in its name (truncated, overwritten: `damaged`)
        ends the run of chunks there: it is named on stderr, removed and computed again."""
        spans = {}
        for p in self._files():
            parts = p.stem.split("_")
            if len(parts) == 4 and parts[1].isdigit() and parts[2].isdigit():
                spans[int(parts[1])] = (int(parts[2]), p)
        out, done = [], 0
        while done in spans:
            hi, p = spans[done]
            why = damaged(p)
            if why:
                print(
                    f"jaxacc: warning: checkpoint chunk {p} (rows {done}:{hi}) is damaged "
                    f"({why}); computing it again",
                    file=sys.stderr,
                )
                p.unlink(missing_ok=True)
                break
            out.append((done, hi, p))
            done = hi
        return out

    def write(self, lo, hi, arrays):
        """Store the arrays of rows `lo:hi` (compressed; atomic), the SHA-256 of the file's
        bytes in its name (`chunk_<lo>_<hi>_<sha256[:16]>.npz`)."""
        for old in self.folder.glob(f"chunk_{lo:012d}_{hi:012d}_*.npz"):
            old.unlink()
        tmp = self.folder / f"tmp_{lo:012d}.npz"
        np.savez_compressed(tmp, **arrays)
        digest = _sha256(tmp)[:16]
        os.replace(tmp, self.folder / f"chunk_{lo:012d}_{hi:012d}_{digest}.npz")

    @staticmethod
    def read(path):
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def damaged(path):
    """Why the chunk file at `path` cannot be trusted ("checksum mismatch", "unreadable: ..."),
    or "" when its bytes match the checksum its name carries."""
    try:
        digest = _sha256(path)
    except OSError as e:
        return f"unreadable: {e.strerror}"
    return "" if digest.startswith(path.stem.split("_")[-1]) else "checksum mismatch"
