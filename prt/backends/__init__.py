"""Optional fast paths, and the one switch that turns them on and off.

The reference implementation of every step is numpy/scipy (always there). Two optional backends
speed it up; each is used only where it is both *enabled* and *available*:

``numba``
    numba kernels (this folder): the transfer precompute's rays, Haar and sparsification
    (:mod:`~prt.backends.transfer_kernels`), the relight product (:mod:`~prt.backends.relight_kernels`),
    the refinement's edge terms (:mod:`~prt.backends.edge_kernels`) and the lat-long to cube projection
    (:mod:`~prt.backends.cube_kernels`). Same bits as the reference everywhere except the relight
    (float32 partial sums: within ``RELIGHT_TOLERANCE`` of it, tests/test_fast_paths.py).
``embree``
    the Embree 4 library that the embreex wheel ships, called directly (:mod:`~prt.backends.embree`):
    the fused numba transfer kernel traces its own ``rtcOccluded8`` packets (needs ``numba`` too;
    without it rays go through embreex calls, same bits).

The switch, either of:

* ``PRT_BACKENDS`` in the environment: a comma-separated list of the backends to enable
  (``numba,embree``, ``numba``), or ``none`` for the reference alone; unset or empty: all;
* :func:`use` in code: ``prt.backends.use("numba")`` sets the list until changed, and
  ``with prt.backends.use():`` (no names: the reference alone) restores the previous list on exit.

:func:`enabled` is what the library asks; :func:`active` names what a run used (for run metadata).
"""
from __future__ import annotations

import importlib.util
import os

#: the optional backends, with what each needs
BACKENDS = {
    "numba": "numba kernels (pip install numba)",
    "embree": "direct Embree 4 calls from the numba transfer kernel (the library inside the embreex wheel)",
}

#: the environment variable that chooses the backends (see the module docstring)
ENV = "PRT_BACKENDS"

_OVERRIDE: list = []  # stack of frozensets set by use(); empty: the environment decides


def _parse(text: str, where: str) -> frozenset:
    words = [w.strip().lower() for w in str(text).split(",") if w.strip()]
    if not words:
        return frozenset(BACKENDS)
    if words == ["none"] or words == ["reference"]:
        return frozenset()
    bad = [w for w in words if w not in BACKENDS]
    if bad:
        raise ValueError(f"{where}: unknown backend {bad[0]!r}; choose from {', '.join(BACKENDS)}, or none")
    return frozenset(words)


def requested() -> frozenset:
    """The backends asked for: the innermost :func:`use`, else ``PRT_BACKENDS``, else all."""
    if _OVERRIDE:
        return _OVERRIDE[-1]
    return _parse(os.environ.get(ENV, ""), ENV)


def available(name: str) -> bool:
    """Whether backend ``name`` can run here (its package or library is installed)."""
    if name == "numba":
        return importlib.util.find_spec("numba") is not None
    if name == "embree":
        from .embree import library_path

        return available("numba") and library_path() is not None
    raise ValueError(f"unknown backend {name!r}; choose from {', '.join(BACKENDS)}")


def enabled(name: str) -> bool:
    """Whether the library should use backend ``name`` now: requested and available.

    A kernel that is enabled but fails to load or fails its self-check is not used either (each
    loader falls back to the reference and says nothing: the numbers are the same)."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; choose from {', '.join(BACKENDS)}")
    req = requested()
    if name == "embree" and "numba" not in req:  # the direct calls are made from the numba kernel
        return False
    return name in req and available(name)


def active() -> tuple:
    """The backends enabled now, in :data:`BACKENDS` order (``()``: the numpy/scipy reference alone)."""
    return tuple(n for n in BACKENDS if enabled(n))


class use:
    """Enable exactly the backends ``names`` (none: the reference alone).

    Called plainly it sets them until the next change; used as a context manager it restores the
    previous choice on exit::

        prt.backends.use("numba")            # from now on: numba, no direct Embree
        with prt.backends.use():             # the numpy/scipy reference inside the block
            ...
    """

    def __init__(self, *names: str):
        chosen = _parse(",".join(names), "prt.backends.use") if names else frozenset()
        _OVERRIDE.append(chosen)
        self._depth = len(_OVERRIDE)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        del _OVERRIDE[self._depth - 1:]
        return False


def reset() -> None:
    """Forget every :func:`use`: the environment decides again."""
    _OVERRIDE.clear()
