"""smlm's exceptions: every error smlm raises is an ``SmlmError``, and also
the built-in exception a Python user expects (``ValueError`` for bad input,
``FileNotFoundError`` for a missing file)."""


class SmlmError(Exception):
    """Base class of smlm's errors (the message is the CLI's one line)."""


class SmlmValueError(SmlmError, ValueError):
    """Bad input: a wrong option, dtype, shape, or a file that is not valid."""


class SmlmFileNotFoundError(SmlmError, FileNotFoundError):
    """A movie, camera directory or table that does not exist."""
