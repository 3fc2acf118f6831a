"""TOML text -> validated :class:`prt.scene.schema.SceneSpec`, with pydantic's errors turned into one
line ``"<file>: <field>: <what is wrong>"``."""
from __future__ import annotations

import os
import re
import tomllib

from pydantic import ValidationError

from prt.errors import InputError, one_line
from prt.scene.schema import (BoxSpec, CameraSpec, EnvironmentSpec, EnvSourceSpec, GridSpec, IcosphereSpec, ObjectSpec,
                              SceneSpec, SkySpec, TorusSpec, _short)

_TYPE_WORDS = {
    "float_type": "expected a number", "int_type": "expected an integer", "string_type": "expected a string",
    "bool_type": "expected true or false", "list_type": "expected an array", "finite_number":
    "expected a finite number", "literal_error": "expected one of", "int_from_float": "expected an integer",
}


def _loc(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _describe(err) -> str:
    """One pydantic error dict -> ``"<field>: <message>"``."""
    loc, typ, msg = err["loc"], err["type"], err["msg"]
    where = _loc(loc)
    if typ == "missing":
        text = "missing required key"
        if loc == ("object",):
            text = "no objects: add at least one [[object]] table"
    elif typ == "value_error":
        text = msg.removeprefix("Value error, ")
        # validators that name a sub-field put it first: "width: must be even"
        m = re.match(r"^([a-z_]+): (.*)$", text)
        if m and m.group(1) in _field_names():
            where, text = f"{where}.{m.group(1)}" if where else m.group(1), m.group(2)
    elif typ == "list_type" and loc and loc[-1] in ("object", "alternates"):
        text = f"expected an array of tables: write [[{_loc(loc)}]] once per entry, got {_short(err['input'])}"
    elif typ == "literal_error":
        text = f"{msg.removeprefix('Input should be ')}, got {_short(err['input'])}"
        text = "expected " + text
    elif typ in _TYPE_WORDS:
        text = f"{_TYPE_WORDS[typ]}, got {_short(err['input'])}"
    else:
        text = msg.replace("Input should be", "must be")
        text = f"{text}, got {_short(err['input'])}"
    return f"{where}: {text}" if where else text


def _field_names() -> set:
    names = set()
    for m in (SkySpec, EnvSourceSpec, EnvironmentSpec, CameraSpec, GridSpec, IcosphereSpec, BoxSpec, TorusSpec,
              ObjectSpec, SceneSpec):
        names.update(m.model_fields)
    return names


def parse_scene_text(text: str, where: str = "scene") -> SceneSpec:
    """Parse and validate TOML text (no file is read). ``where`` names the source in messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(one_line(f"{where}: TOML syntax error: {exc}")) from None
    return validate_scene_dict(data, where)


def validation_error(where: str, exc: ValidationError) -> InputError:
    """One line naming ``where`` and the first problem of a pydantic ``exc`` (and how many more)."""
    errs = exc.errors()
    more = f" (and {len(errs) - 1} more problem{'s' if len(errs) > 2 else ''})" if len(errs) > 1 else ""
    return InputError(one_line(f"{where}: {_describe(errs[0])}{more}"))


def validate_scene_dict(data: dict, where: str = "scene") -> SceneSpec:
    """Validate an already parsed TOML document."""
    try:
        return SceneSpec.model_validate(data)
    except ValidationError as exc:
        raise validation_error(where, exc) from None


def read_toml_text(path, what: str) -> str:
    """The UTF-8 text of the TOML file ``path``; ``what`` (e.g. ``"scene file"``) names it in the one-line
    InputError of an absent, unreadable or non-UTF-8 file."""
    where = os.fspath(path)
    try:
        with open(where, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise InputError(f"{where}: {what} not found") from None
    except IsADirectoryError:
        raise InputError(f"{where}: is a directory, not a {what}") from None
    except OSError as exc:
        raise InputError(one_line(f"{where}: cannot read {what} ({exc.strerror or exc})")) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{where}: not UTF-8 text (bad byte at offset {exc.start}); a {what} is TOML") from None


def read_scene_spec(path) -> SceneSpec:
    """Read and validate a scene file (its assets are not touched)."""
    return parse_scene_text(read_toml_text(path, "scene file"), os.fspath(path))
