"""The one exception the CLI turns into a one-line message and a non-zero exit."""


class UserError(Exception):
    """Bad input or a missing device: `str(err)` says what is wrong and what to do. Exit code 2."""
