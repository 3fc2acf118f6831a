"""One exception type for bad user input: the command line prints its message as one line, exit 2."""


class InputError(ValueError):
    """Bad user input. The message names the file or field and says what is wrong."""


def fail(where, what):
    """Raise an :class:`InputError` reading ``"<where>: <what>"``."""
    raise InputError(f"{where}: {what}")
