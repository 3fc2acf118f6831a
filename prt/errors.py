"""One exception type for bad user input: the command line prints its message as one line, exit 2."""


class InputError(ValueError):
    """Bad user input. The message names the file or field and says what is wrong."""


def one_line(s) -> str:
    """``s`` with every run of whitespace (newlines included) collapsed to one space."""
    return " ".join(str(s).split())
