"""One error type per kind of user mistake; the CLI catches `JaxaccError` once and prints it."""


class JaxaccError(Exception):
    """Base of every error that is the user's to fix (printed as one line, exit code 2)."""


class ConfigError(JaxaccError):
    """A config file or a dotted key is wrong; the message names the file and key."""


class DataError(JaxaccError):
    """A CSV file is wrong; the message names the file, row and column."""
