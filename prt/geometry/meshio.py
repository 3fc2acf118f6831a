"""Reading triangle meshes from files (trimesh) into plain arrays: welding duplicate positions,
dropping unreferenced vertices, one-line errors naming the file."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from prt.errors import InputError, one_line
from prt.geometry import mesh as _mesh

#: mesh formats accepted for ``file`` (read by trimesh)
MESH_EXTENSIONS = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")


def load_mesh_file(p: Path, weld: bool, where: str, field: str):
    """``(positions (n, 3) float64, faces (m, 3) int64)`` of a mesh file, duplicates welded."""
    import trimesh

    ext = p.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise InputError(f"{where}: {field}: unsupported mesh format {ext or '(none)'!r} "
                         f"(use {', '.join(MESH_EXTENSIONS)})")
    if ext in (".obj", ".off"):
        try:
            with open(p, "rb") as fh:
                head = fh.read(1 << 20)
        except OSError as exc:
            raise InputError(one_line(f"{where}: {field}: cannot read {p} ({exc.strerror or exc})")) from None
        if b"\0" in head:
            raise InputError(f"{where}: {field}: {p} is not a text {ext[1:].upper()} file (it holds binary data)")
        try:
            head.decode("utf-8")
        except UnicodeDecodeError as exc:
            if len(head) < (1 << 20) or exc.start < len(head) - 4:  # not a character cut at the read limit
                raise InputError(f"{where}: {field}: {p} is not UTF-8 text (bad byte at offset {exc.start})") from None
    try:
        m = trimesh.load(os.fspath(p), force="mesh", process=False)
        v = np.asarray(getattr(m, "vertices", np.zeros((0, 3))), dtype=np.float64)
        f = np.asarray(getattr(m, "faces", np.zeros((0, 3))), dtype=np.int64)
    except InputError:
        raise
    except Exception as exc:  # the readers raise many kinds of errors on corrupt files
        raise InputError(one_line(f"{where}: {field}: cannot read mesh {p} ({type(exc).__name__}: {exc})")[:300]) \
            from None
    f = f.reshape(-1, 3) if f.size and f.ndim == 2 and f.shape[1] == 3 else f
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise InputError(f"{where}: {field}: {p} has no triangle faces (points or lines only, or empty)")
    try:
        v, f = _mesh.validate_mesh(v, f, f"{field}: {p}")
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    if weld:
        v, f = weld_vertices(v, f)
    else:
        v, f = drop_unreferenced(v, f)
    if len(f) == 0:
        raise InputError(f"{where}: {field}: {p} has only degenerate faces (each repeats a vertex)")
    return v, f


def weld_vertices(positions, faces):
    """Merge vertices at exactly the same position (OBJ files split them at UV seams), drop faces that
    then repeat a vertex and vertices no face uses. Keeps first-occurrence order.

    positions : (n, 3) float64, faces : (m, 3) int64 -> the same, smaller.
    """
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    _, first, inv = np.unique(p, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # unique rows sorted by first occurrence
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    f = rank[inv.reshape(-1)][f]
    p = p[first[order]]
    return drop_unreferenced(p, f)


def drop_unreferenced(positions, faces):
    """Drop faces with a repeated vertex index and vertices no face references (order kept)."""
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    keep_f = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    f = f[keep_f]
    used = np.zeros(len(p), bool)
    used[f.ravel()] = True
    remap = np.cumsum(used) - 1
    return p[used], remap[f]
