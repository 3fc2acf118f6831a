"""File and folder names built from user text: the one place they are made.

Scene, object and environment names (and any future label such as a sweep's) come from scene files,
which people share: none of them may steer a write outside the output folder. Two layers:

1. the scene-file schema (:func:`prt.scene.schema.name_problem`) rejects names with a path separator,
   ``..``, control characters or more than :data:`prt.scene.schema.MAX_NAME_LENGTH` characters,
   with one line naming the file and the field, before anything runs;
2. every file or folder name made from a name goes through :func:`safe_name` (total: it maps any
   string, even one that never passed the schema, to one safe path component), and every write
   under an output folder through :func:`output_path`, which also checks that the resolved path
   stays inside that folder. :func:`check_distinct` refuses two names that map to one file.
"""
from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from prt.errors import InputError

#: characters a safe name keeps; every run of other characters becomes one "_"
_UNSAFE_RUN = re.compile(r"[^A-Za-z0-9._-]+")


#: longest slug kept before the hash
MAX_SLUG = 64


#: longest name passed unchanged (file systems allow 255 bytes per name; a slug-plus-hash with a
#: suffix such as "_error.png" stays well below this, so it passes :func:`output_path` unchanged)
MAX_SAFE = 128


#: hex digits of sha256(name) appended when the slug differs from the name
HASH_DIGITS = 8


#: names Windows reserves for devices (with any extension): given a hash so a report copies anywhere
_RESERVED = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(10)), *(f"LPT{i}" for i in range(10))}


def safe_name(text) -> str:
    """One path component for ``text``: ``text`` itself when it is already safe, else a slug of it
    plus ``-`` and :data:`HASH_DIGITS` hex digits of its SHA-256.

    Safe means: non-empty, only ``[A-Za-z0-9._-]``, no leading ``.`` or ``-``, at most
    :data:`MAX_SAFE` characters, not a reserved device name. The slug replaces every run of other
    characters by ``_``, strips leading and trailing ``._-`` and is cut to :data:`MAX_SLUG`
    characters, so the result never contains a separator, is never ``.`` or ``..`` and never starts
    with a dot. Distinct names that are not already safe get distinct hashes; a safe name can still
    equal another name's slug-plus-hash, which :func:`check_distinct` detects.

    >>> safe_name("ground"), safe_name("../../x")[:2]
    ('ground', 'x-')
    """
    text = str(text)
    if _is_safe(text):
        return text
    slug = _UNSAFE_RUN.sub("_", text).strip("._-")[:MAX_SLUG].rstrip("._-") or "_"
    digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:HASH_DIGITS]
    return f"{slug}-{digest}"


def _is_safe(text: str) -> bool:
    return (0 < len(text) <= MAX_SAFE and not _UNSAFE_RUN.search(text) and text[0] not in ".-"
            and text.split(".")[0].upper() not in _RESERVED)


def output_path(root, *names) -> Path:
    """``root / safe_name(n1) / safe_name(n2) ...``: where a file named by user text is written.

    Fixed names such as ``"reference.png"`` are already safe and pass unchanged; compose user text
    with a suffix as ``safe_name(text) + ".png"`` (so a hash never lands after the suffix). Raises
    :class:`InputError` if the resolved path is not strictly inside the resolved ``root`` (a symbolic
    link in the output folder pointing elsewhere, say), so nothing can be written outside it.
    """
    if not names:
        raise ValueError("output_path: give at least one name below the root")
    parts = [safe_name(n) for n in names]
    path = Path(root).joinpath(*parts)
    top = Path(root).resolve()
    real = path.resolve()
    if top not in real.parents:
        raise InputError(f"{os.fspath(path)}: resolves to {os.fspath(real)}, outside the output folder {os.fspath(top)}")
    return path


def relative_name(*names) -> str:
    """``safe_name(n1)/safe_name(n2)/...``: the link to :func:`output_path`'s file from its root (HTML)."""
    return "/".join(safe_name(n) for n in names)


def check_distinct(named, *, what: str = "names", reserved=()) -> None:
    """Refuse two names that map to one file or folder.

    named : ``[(name, source), ...]`` (source: the scene file or field a name comes from, for the message);
    reserved : file names the caller writes itself beside them (e.g. ``"index.html"``).

    Names are compared by :func:`safe_name`, case-folded (macOS and Windows file systems ignore
    case). Raises :class:`InputError` with one line naming both sources.
    """
    seen = {safe_name(r).casefold(): (r, "the report's own file") for r in reserved}
    for name, source in named:
        key = safe_name(name).casefold()
        if key in seen:
            other, where = seen[key]
            raise InputError(f"{source}: {what}: {name!r} and {other!r} ({where}) map to the same output "
                             f"file {safe_name(name)!r}; rename one")
        seen[key] = (name, source)
