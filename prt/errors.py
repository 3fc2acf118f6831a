"""One exception type for bad user input: the command line prints its message as one line, exit 2."""


class InputError(ValueError):
    """Bad user input. The message names the file or field and says what is wrong."""


def one_line(s) -> str:
    """``s`` with every run of whitespace (newlines included) collapsed to one space."""
    return " ".join(str(s).split())


def check_choice(name: str, value, choices):
    """``value`` when it is one of the values of the ``typing.Literal`` type ``choices`` (the one list of
    them, read with ``typing.get_args``), else :class:`InputError` naming ``name``."""
    import typing

    allowed = typing.get_args(choices)
    if not any(isinstance(value, type(a)) and value == a for a in allowed):
        raise InputError(f"{name}: unknown {value!r}, choose one of {', '.join(map(str, allowed))}")
    return value


def unknown_choice(items, allowed, noun: str, *, also: str = "") -> str | None:
    """The message for the first of ``items`` not in ``allowed``, ``"unknown {noun} 'x' (choose from a, b{also})"``,
    or None when every item is allowed (the caller raises it with its field's name)."""
    bad = [x for x in items if x not in allowed]
    if not bad:
        return None
    return f"unknown {noun} {bad[0]!r} (choose from {', '.join(map(str, allowed))}{also})"
