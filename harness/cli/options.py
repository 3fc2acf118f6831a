"""Dataclass configs whose field docstrings become ``--help`` (as nerfstudio does)."""
from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing


def check_out_dir(path, option: str = "--out") -> str:
    """Check, before any work and without writing anything, that ``path`` can be an output or cache folder: not an
    empty name, not a file, and either a writable folder or one that can be made in the nearest folder above it
    that exists (no part of the path a file). Otherwise a one-line :class:`prt.errors.InputError` naming
    ``option``, not a traceback once the work is done. Returns ``path``."""
    import os

    from prt.errors import InputError

    p = os.fspath(path) if path is not None else ""
    if not p:
        raise InputError(f"{option}: expected a folder, got an empty path")
    if os.path.exists(p) and not os.path.isdir(p):
        raise InputError(f"{option}: {p} exists and is not a folder")
    # every leading part of the path as given (a '..' after a file, a dangling link): each must be a folder where
    # it exists; the deepest that exists must be writable
    parts = p.split(os.sep)
    last = "." if not os.path.isabs(p) else os.sep
    for i in range(1, len(parts) + 1):
        prefix = os.sep.join(parts[:i]) or os.sep
        if not os.path.lexists(prefix):
            break
        if not os.path.isdir(prefix):
            raise InputError(f"{option}: {p}: {prefix} is not a folder, so no folder can be made there")
        last = prefix
    if not os.access(last, os.W_OK | os.X_OK):
        raise InputError(f"{option}: {p}: {last} is not writable")
    return p


def field_docs(cls) -> dict:
    """``{field: docstring}`` from the string literal that follows each field in the class body."""
    docs = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body
        for a, b in zip(body, body[1:]):
            if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr) \
                    and isinstance(getattr(b, "value", None), ast.Constant) and isinstance(b.value.value, str):
                docs[a.target.id] = " ".join(b.value.value.split())
    return docs


def _floats(s) -> tuple:
    """``"10,20.5"`` -> ``(10.0, 20.5)`` (argparse reports a bad number as an invalid value)."""
    return tuple(float(x) for x in str(s).split(",") if x.strip())


def _parse_k(s):
    return s if s == "all" else int(s)


def literal_choices(cls) -> dict:
    """``{field: (value, ...)}`` for the fields of dataclass ``cls`` typed ``typing.Literal[...]`` (the
    values read from the type itself, ``typing.get_args``)."""
    try:
        hints = typing.get_type_hints(cls)
    except Exception:  # noqa: BLE001 - an annotation that does not resolve: no choices, plain options
        return {}
    return {name: typing.get_args(t) for name, t in hints.items() if typing.get_origin(t) is typing.Literal}


def add_dataclass_args(parser, cls, prefix="", skip=()):
    """Add ``--<field>`` options for every field of dataclass ``cls`` (defaults shown in help; a
    ``Literal`` field offers its values as ``choices``)."""
    docs = field_docs(cls)
    choices = literal_choices(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        if dataclasses.is_dataclass(default):  # a nested config: --<field>.<its field> (as nerfstudio)
            add_dataclass_args(parser, type(default), prefix=f"{prefix}{f.name}.")
            continue
        if isinstance(default, tuple):  # a list of numbers: comma-separated
            parser.add_argument("--" + prefix + f.name.replace("_", "-"), dest=prefix + f.name, type=_floats,
                                default=None, metavar="X,Y,...",
                                help=f"{docs.get(f.name, '')} (default: none)".replace("%", "%%"))
            continue
        name = "--" + prefix + f.name.replace("_", "-")
        typ = f.type if not isinstance(f.type, str) else f.type
        help_ = f"{docs.get(f.name, '')} (default: {default})".replace("%", "%%")  # argparse %-formats help
        if f.name in choices:
            parser.add_argument(name, dest=prefix + f.name, choices=choices[f.name], default=None, help=help_)
        elif typ in (bool, "bool"):
            # a flag that is on by default is turned off by --no-NAME
            action = argparse.BooleanOptionalAction if default is True else "store_true"
            parser.add_argument(name, dest=prefix + f.name, action=action, default=None, help=help_)
        elif "int | str" in str(typ):
            parser.add_argument(name, dest=prefix + f.name, type=_parse_k, default=None, metavar="K", help=help_)
        else:
            conv = {"int": int, "float": float, "str": str}.get(str(typ).split()[0].replace("<class '", "").strip("'>"), str)
            if isinstance(default, int) and not isinstance(default, bool):
                conv = int
            elif isinstance(default, float):
                conv = float
            parser.add_argument(name, dest=prefix + f.name, type=conv, default=None, help=help_)


def dataclass_from_args(cls, args, prefix="", base=None):
    """Build ``cls`` from parsed args (options left unset keep ``base``'s or the default value)."""
    base = base if base is not None else cls()
    changes = {}
    for f in dataclasses.fields(cls):
        sub = getattr(base, f.name)
        if dataclasses.is_dataclass(sub):
            changes[f.name] = dataclass_from_args(type(sub), args, prefix=f"{prefix}{f.name}.", base=sub)
            continue
        v = getattr(args, prefix + f.name, None)
        if v is not None:
            changes[f.name] = v
    return dataclasses.replace(base, **changes)


def add_memory_option(parser) -> None:
    """``--max-memory SIZE``: the memory a command may plan to use (:mod:`prt.memory`)."""
    parser.add_argument("--max-memory", default=None, metavar="SIZE",
                        help="refuse to start work whose estimated peak memory exceeds SIZE (e.g. 8G, 512M; "
                             "default: the memory available, the smaller of the cgroup limit and MemAvailable)")
