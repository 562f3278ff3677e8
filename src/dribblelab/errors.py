"""User-facing errors: each names what is wrong and what to do about it.

The CLI prints them on one line and exits with status 2. The subclasses are also
the builtin exception a caller would expect (a missing input is a
FileNotFoundError, a bad record a ValueError)."""


class DribbleError(Exception):
  """A user-facing error: one line naming what is wrong and what to do."""


class MissingInputError(DribbleError, FileNotFoundError):
  """An input file the command needs does not exist."""


class BadRecordsError(DribbleError, ValueError):
  """An evaluation records file cannot be read or used."""


def require_positive(**values: float | None) -> None:
  """Raise for any given option that is zero or negative (None means unset)."""
  for name, value in values.items():
    if value is not None and value <= 0:
      raise DribbleError(f"--{name.replace('_', '-')} must be positive, got {value}.")
