"""Atomic on-disk cache of precomputed transfers and refined meshes (``<cache_dir>/transfer``).

Two kinds of entry, each one ``.npz`` file written through :func:`prt.io.atomic_path` (a temporary
``.tmp-*`` file renamed over the final name), so a run killed at any instant leaves either the
complete entry or none, never half of one:

* ``<key>.transfer.npz``: a :class:`prt.transfer.Transfer` in its stored format (float16 by default,
  :mod:`prt.transfer.compact`; :meth:`Transfer.save` / ``load``, versioned);
* ``<key>.refined.npz``: a refined object (``positions (n, 3) float64``, ``faces (m, 3) int64``,
  ``normals (n, 3) float64``), its transfer (the arrays of :meth:`Transfer.to_arrays`), and the
  refinement stats as JSON.

Keys hash everything the result depends on: the scene's geometry (positions, faces, normals and
albedo of every object, since any of them may occlude), the object index, the PRT fields that change
a transfer (R, rel_threshold, storage), the :class:`prt.refine.RefineConfig`, the lighting for the
``lighting`` criterion (environment content, R, env_supersample) and :func:`code_version`, a hash of
the source of every prt module a transfer or a refinement runs through (so a code change never
reuses a stale entry). The camera is not part of the key: a transfer does not depend on it.

A corrupt or unreadable entry (e.g. written by an older format) is treated as a miss and
recomputed; stray ``.tmp-*`` files from a killed run are ignored.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from pathlib import Path

import numpy as np

#: bump when the layout of an entry changes
FORMAT_VERSION = 3


#: prt subpackages and modules whose code determines a transfer or a refinement (every .py under a
#: folder counts)
_CODE_MODULES = ("backends", "basis", "geometry", "lighting", "refine", "relight", "transfer", "config.py",
                 "pipeline.py")


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """Hash of the source of the prt modules that compute transfers and refinements."""
    import prt

    root = Path(prt.__file__).resolve().parent
    h = hashlib.sha256(str(FORMAT_VERSION).encode())
    for m in _CODE_MODULES:
        for p in sorted((root / m).rglob("*.py")) if (root / m).is_dir() else [root / m]:
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes() if p.exists() else b"")
    return h.hexdigest()[:16]


def geometry_key(scene) -> str:
    """Hash of every object's positions, faces, normals and albedo (not the camera, not the lights)."""
    h = hashlib.sha256()
    for o in scene.objects:
        for a in (o.positions, o.faces, o.normals, o.albedo):
            a = np.ascontiguousarray(a)
            h.update(repr((a.dtype.str, a.shape)).encode())
            h.update(a.tobytes())
        h.update(repr((o.refine, o.grid)).encode())
    return h.hexdigest()[:16]


def _prt_fields(prt_cfg) -> tuple:
    return (int(prt_cfg.R), float(prt_cfg.rel_threshold), str(prt_cfg.storage))


def transfer_key(scene, index: int, prt_cfg) -> str:
    """Key of the transfer of object ``index`` of ``scene`` (its own vertices)."""
    parts = ("transfer", geometry_key(scene), int(index), _prt_fields(prt_cfg), code_version())
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:24]


def refined_key(scene, index: int, refine_cfg, prt_cfg, environment=None) -> str:
    """Key of ``refine_scene(scene, refine_cfg, prt_cfg, index)``; ``environment`` matters only for the
    adaptive ``lighting``, ``family`` and ``midpoint`` criteria (its content hash, with R and env_supersample;
    a family's members are made from it and from the settings in ``refine_cfg``); the camera only for a
    priority that weighs the faces by their pixels in its image (:data:`prt.refine.config.SCREEN_PRIORITIES`)."""
    from prt.refine.config import SCREEN_PRIORITIES, resolved_priority

    rc = dataclasses.asdict(refine_cfg)
    if not rc.get("min_edge") or refine_cfg.method == "uniform":  # no floor (uniform meshes take none): the
        rc.pop("min_edge", None)                                    # key's fields as before the floor existed
    else:
        rc["min_edge"] = float(rc["min_edge"])  # 1 and 1.0, or a numpy float, are one floor
    if not rc.get("flip") or refine_cfg.method == "uniform":  # no flips: the key's fields as before flips existed
        rc.pop("flip", None)
    else:
        rc["flip"] = True
    if rc.get("split") == "red_green":  # the default split (and no edge-split setting): the keys of the meshes
        del rc["split"]                  # made before edge splits existed
        rc.pop("edge_min_angle_deg", None)
    light = None
    if refine_cfg.method == "adaptive" and refine_cfg.criterion in ("lighting", "family", "midpoint"):
        if environment is None:
            environment = scene.environment
        light = (environment.key(), int(prt_cfg.R), int(prt_cfg.env_supersample))
        if refine_cfg.criterion in ("family", "midpoint") and refine_cfg.family.alternates:
            light += tuple(e.key() for e in scene.extra_environments)
    together = tuple(scene.refined_indices()) if refine_cfg.method == "adaptive" else None  # one budget
    view = None
    if refine_cfg.method == "adaptive" and resolved_priority(refine_cfg) in SCREEN_PRIORITIES:
        view = repr(dataclasses.astuple(scene.camera))
    parts = ("refined", geometry_key(scene), int(index), together, sorted(rc.items()), _prt_fields(prt_cfg), light,
             code_version()) + ((view,) if view is not None else ())
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:24]


class TransferCache:
    """Transfers and refined meshes under ``root`` (created on the first write)."""

    def __init__(self, root):
        self.root = Path(root)

    # ------------------------------------------------------------------ transfers
    def _tpath(self, key) -> Path:
        return self.root / f"{key}.transfer.npz"

    def get_transfer(self, key):
        """The cached :class:`Transfer` or None (absent or unreadable)."""
        from prt.errors import InputError
        from prt.transfer.matrix import Transfer

        p = self._tpath(key)
        if not p.is_file():
            return None
        try:
            return Transfer.load(p)
        except InputError:
            return None

    def put_transfer(self, key, transfer) -> None:
        transfer.save(self._tpath(key))

    # ------------------------------------------------------------------ refined meshes
    def _rpath(self, key) -> Path:
        return self.root / f"{key}.refined.npz"

    def get_refined(self, key):
        """``(positions, faces, normals, Transfer, stats)`` or None."""
        from prt.transfer.matrix import Transfer

        p = self._rpath(key)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                T = Transfer.from_arrays(z, p)
                out = (np.array(z["positions"], np.float64), np.array(z["faces"], np.int64),
                       np.array(z["normals"], np.float64), T, json.loads(str(z["stats"])))
        except Exception:  # corrupt or foreign entry: recompute
            return None
        if len(out[0]) != T.n or out[2].shape != out[0].shape:
            return None
        return out

    def put_refined(self, key, *, positions, faces, normals, transfer, stats) -> None:
        from prt.io import save_npz_atomic

        save_npz_atomic(self._rpath(key), positions=np.asarray(positions, np.float64),
                        faces=np.asarray(faces, np.int64), normals=np.asarray(normals, np.float64),
                        stats=np.array(json.dumps(_jsonable(stats))), **transfer.to_arrays())

    def entries(self) -> list:
        """Complete entries on disk (``.tmp-*`` files excluded)."""
        if not self.root.is_dir():
            return []
        return sorted(p for p in self.root.iterdir() if p.suffix == ".npz" and not p.name.startswith(".tmp-"))


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x

