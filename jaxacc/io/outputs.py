"""The result files of one command, all or none: written under temporary names, renamed into the
`--out` folder once every one is complete.

`Outputs(folder)` is a context manager: the command writes its files into `stage.dir`
(`DIR/.partial-<pid>/`, same file system, final file names) and, when the block ends without an
exception, they are moved into DIR one rename each (`os.replace`, atomic per file). On an error,
Ctrl-C or SIGTERM the staging folder is removed: DIR keeps what it had (a checkpoint, the files of
an earlier complete run) and gets none of the new files. A `.partial-*` folder left in DIR (the
process was killed with SIGKILL) says that a run did not finish.

`DIR/.outputs` lists the files of the last complete set (one relative path a line). A commit
removes those of the previous set that the new one does not rewrite (a plot or warnings.json
that this run has no reason to write is not left from an earlier run), and `clear(DIR)` removes
the whole previous set: `sweep` and `montecarlo` call it when they start over (no `--resume`),
when they also drop the old checkpoint, so that an interrupted new run does not leave the old
run's results beside its own checkpoint.

`stage.writing(name)` names the file being written in any I/O error without a file name (a full
disk raises ENOSPC from `write()`, which knows no path), so the command can say which file failed.
"""

import contextlib
import os
import shutil
from pathlib import Path

MANIFEST = ".outputs"


@contextlib.contextmanager
def replacing(path):
    """A temporary path beside the file `path` (same file system) for the block to write; when
    the block ends without an exception it replaces `path` (one rename, atomic), otherwise it
    is removed and `path` stays as it was."""
    path = os.fspath(path)
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _listed(folder):
    try:
        return (Path(folder) / MANIFEST).read_text().splitlines()
    except FileNotFoundError:
        return []


def _remove(folder, rel):
    path = Path(folder) / rel
    path.unlink(missing_ok=True)
    for parent in path.parents:  # a fleet's DIR/<stream>/ once empty
        if parent == Path(folder) or not parent.is_relative_to(folder):
            break
        with contextlib.suppress(OSError):
            parent.rmdir()


def clear(folder):
    """Remove the files of the folder's last complete set of outputs (`MANIFEST`)."""
    for rel in _listed(folder):
        _remove(folder, rel)
    (Path(folder) / MANIFEST).unlink(missing_ok=True)


class Outputs:
    """Stage the files of one command in `folder` (see the module docstring)."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.dir = self.folder / f".partial-{os.getpid()}"

    def __enter__(self):
        self.folder.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(self.dir, ignore_errors=True)
        self.dir.mkdir()
        return self

    @contextlib.contextmanager
    def writing(self, name):
        """Context: an OSError without a file name raised inside is given `folder/name`."""
        try:
            yield self.dir / name
        except OSError as e:
            if e.filename is None:
                raise OSError(e.errno, e.strerror or str(e), str(self.folder / name)) from e
            raise

    def final(self, paths):
        """The paths the staged `paths` (in `dir`, or bare file names) will have once
        committed."""
        return [
            self.folder / (p.relative_to(self.dir) if p.is_relative_to(self.dir) else p.name)
            for p in map(Path, paths)
        ]

    def commit(self):
        """Move every staged file into the folder (one rename each; a staged subfolder, e.g. a
        fleet's DIR/<stream>/, becomes that subfolder of DIR); returns their paths."""
        out, names = [], []
        for p in sorted(q for q in self.dir.rglob("*") if not q.is_dir()):
            rel = p.relative_to(self.dir)
            target = self.folder / rel
            with self.writing(str(rel)):
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(p, target)
            out.append(target)
            names.append(str(rel))
        shutil.rmtree(self.dir)
        for rel in set(_listed(self.folder)) - set(names):
            _remove(self.folder, rel)
        with self.writing(MANIFEST), replacing(self.folder / MANIFEST) as tmp:
            Path(tmp).write_text("".join(f"{n}\n" for n in names))
        return out

    def __exit__(self, exc_type, *exc):
        if exc_type is None:
            self.commit()
        else:
            shutil.rmtree(self.dir, ignore_errors=True)
        return False
