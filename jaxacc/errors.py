"""One error type per kind of user mistake; the CLI catches `JaxaccError` once and prints it."""


class JaxaccError(Exception):
    """Base of every error that is the user's to fix (printed as one line, exit code 2)."""


class ConfigError(JaxaccError):
    """A config file or a dotted key is wrong; the message names the file and key."""


class DataError(JaxaccError):
    """A CSV file is wrong; the message names the file, row and column."""


class LockError(JaxaccError):
    """An output folder is in use by another run (its lock file names the process)."""


class ClusterError(JaxaccError):
    """A run on a Dask cluster cannot go on (scheduler gone, no workers left, a chunk that
    kills every worker it runs on). Not the user's input: the CLI exits 1; the checkpoint
    holds every chunk finished so far, so the run resumes with `--resume`."""
