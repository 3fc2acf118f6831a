"""Choosing a Mitsuba 3 variant at run time (never at import): cuda_ad_rgb, else llvm_ad_rgb, else scalar_rgb.

LLVM variants need libLLVM >= 16 (Debian 12's LLVM 15 aborts the process with "Cannot select ...
fmaximum", which no ``try`` can catch), so ``llvm_ad_rgb`` is only tried when a libLLVM >= 16 is
found; ``DRJIT_LIBLLVM_PATH`` is then set to it before drjit is imported, unless the user set it.
"""
from __future__ import annotations

import glob
import os
import re
import sys

#: variant order of preference
PREFERRED = ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")


#: oldest libLLVM major version drjit's LLVM backend works with here (docs/conventions.md)
MIN_LLVM_MAJOR = 16


_STATE: dict = {}


def find_libllvm(min_major: int = MIN_LLVM_MAJOR, dirs=("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu",
                                                          "/usr/lib", "/usr/local/lib")) -> str | None:
    """Path of the newest ``libLLVM*.so*`` with major version >= ``min_major``, or None."""
    best = None
    for d in dirs:
        for p in glob.glob(os.path.join(d, "libLLVM*.so*")):
            m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(p))
            if not m:
                continue
            major = int(m.group(1))
            if major >= min_major and (best is None or major > best[0]):
                best = (major, p)
    return best[1] if best else None


def _llvm_ok() -> tuple[bool, str]:
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        m = re.search(r"(\d+)", os.path.basename(env).replace("libLLVM", ""))
        if m and int(m.group(1)) < MIN_LLVM_MAJOR:
            return False, f"DRJIT_LIBLLVM_PATH={env} is older than LLVM {MIN_LLVM_MAJOR}"
        return os.path.exists(env), f"DRJIT_LIBLLVM_PATH={env}"
    found = find_libllvm()
    if not found:
        return False, f"no libLLVM >= {MIN_LLVM_MAJOR} found (apt-get install libllvm19)"
    if "drjit" not in sys.modules:
        os.environ["DRJIT_LIBLLVM_PATH"] = found
        return True, f"set DRJIT_LIBLLVM_PATH={found}"
    return True, f"found {found} (drjit already imported; it picks the newest libLLVM itself)"


def setup_mitsuba(prefer: str | None = None, verbose: bool = True):
    """Select the best working variant once per process; returns ``(mitsuba module, variant name)``.

    ``prefer`` (or the environment variable ``PRT_MITSUBA_VARIANT``) forces one variant. Prints the
    choice (and why the better ones were skipped) the first time. Raises RuntimeError if none works.
    """
    if "variant" in _STATE:
        import mitsuba as mi

        if mi.variant() != _STATE["variant"]:
            mi.set_variant(_STATE["variant"])
        return mi, _STATE["variant"]
    prefer = prefer or os.environ.get("PRT_MITSUBA_VARIANT")
    order = (prefer,) if prefer else PREFERRED
    notes = []
    llvm_ok, llvm_note = _llvm_ok() if "llvm_ad_rgb" in order else (False, "")
    import drjit as dr
    import mitsuba as mi

    chosen = None
    for v in order:
        if v not in mi.variants():
            notes.append(f"{v}: not compiled in")
            continue
        if v.startswith("cuda") and not dr.has_backend(dr.JitBackend.CUDA):
            notes.append(f"{v}: no CUDA device")
            continue
        if v.startswith("llvm"):
            if not llvm_ok:
                notes.append(f"{v}: {llvm_note}")
                continue
            if not dr.has_backend(dr.JitBackend.LLVM):
                notes.append(f"{v}: drjit could not load libLLVM ({llvm_note})")
                continue
        try:
            mi.set_variant(v)
        except Exception as exc:  # pragma: no cover - depends on the machine
            notes.append(f"{v}: {type(exc).__name__}: {exc}")
            continue
        chosen = v
        break
    if chosen is None:
        raise RuntimeError("no Mitsuba variant works: " + "; ".join(notes))
    _STATE["variant"] = chosen
    _STATE["notes"] = notes
    if verbose:
        extra = f" ({llvm_note})" if chosen.startswith("llvm") else ""
        skipped = f"; skipped {'; '.join(notes)}" if notes else ""
        print(f"mitsuba {mi.MI_VERSION}: variant {chosen}{extra}{skipped}", file=sys.stderr)
    return mi, chosen


def mitsuba_version() -> str:
    import mitsuba as mi

    return str(mi.MI_VERSION)
