"""Where a scene file's assets are: the ``assets`` key, ``${ASSETS}`` expansion, ``PRT_ASSETS``, the
shipped suite and which of its scenes have their files."""
from __future__ import annotations

import os
from pathlib import Path

from prt.errors import InputError
from prt.scene.parse import read_scene_spec
from prt.scene.schema import SceneSpec

#: the environment variable that overrides the ``assets`` key (what ``${ASSETS}`` expands to)
ASSETS_ENV = "PRT_ASSETS"


#: the folder of the shipped scene files and the suite in order (paper first)
SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"


SUITE = ("paper.toml", "bunny_rooitou.toml", "spot_studio.toml", "potsdamer_overcast.toml", "torus_rooitou.toml")


_PLACEHOLDER = "${ASSETS}"


def _assets_dir(spec: SceneSpec, base: Path, where: str, field: str) -> Path:
    env = os.environ.get(ASSETS_ENV)
    if env:
        return Path(os.path.expanduser(env))
    if spec.assets is not None:
        p = Path(os.path.expanduser(spec.assets))
        return p if p.is_absolute() else base / p
    raise InputError(f"{where}: {field}: uses {_PLACEHOLDER} but neither the environment variable {ASSETS_ENV} "
                     f"nor the top-level key 'assets' says where the assets are")


def _resolve(p: str, spec: SceneSpec, base: Path, where: str, field: str) -> tuple[Path, bool]:
    """``(absolute path, uses_placeholder)`` of a file named in the scene."""
    uses = _PLACEHOLDER in p
    if uses:
        p = p.replace(_PLACEHOLDER, os.fspath(_assets_dir(spec, base, where, field)))
    if not p.strip():
        raise InputError(f"{where}: {field}: empty file name")
    q = Path(os.path.expanduser(p))
    if not q.is_absolute():
        q = base / q
    return Path(os.path.normpath(q)), uses


def _asset_files(spec: SceneSpec, base: Path, where: str):
    """Every file the scene needs: ``[(field, path, uses_placeholder), ...]``."""
    out = []
    env = spec.environment
    if env.file is not None:
        out.append(("environment.file", *_resolve(env.file, spec, base, where, "environment.file")))
    for i, a in enumerate(env.alternates):
        if a.file is not None:
            f = f"environment.alternates[{i}].file"
            out.append((f, *_resolve(a.file, spec, base, where, f)))
    for i, o in enumerate(spec.object):
        if o.file is not None:
            f = f"object[{i}].file"
            out.append((f, *_resolve(o.file, spec, base, where, f)))
    return out


def _missing_hint(uses_placeholder: bool) -> str:
    if uses_placeholder:
        return (f" (it is under {_PLACEHOLDER}: set {ASSETS_ENV} to the folder holding envmaps/ and meshes/, "
                f"or fix the 'assets' key)")
    return ""


def scene_assets_missing(path) -> str | None:
    """A one-line reason if a file the scene needs (environment, alternates, meshes) is absent, else None.

    For commands that run many scenes and skip those whose assets are not here. The scene file
    itself must be valid: a malformed file raises :class:`InputError` (that is a bug, not a skip).
    """
    where = os.fspath(path)
    spec = read_scene_spec(where)
    base = Path(where).resolve().parent
    for field, p, uses in _asset_files(spec, base, where):
        if not p.is_file():
            return f"{where}: {field}: {p} not found{_missing_hint(uses)}"
    return None


def list_suite_scenes() -> list[Path]:
    """The shipped scene files, in order: ``scenes/paper.toml`` first, then the suite scenes."""
    return [SCENES_DIR / n for n in SUITE]
