"""Reading a stored transfer value inside the numba kernels, whatever the stored format (imported lazily by
the kernel modules, like numba itself): float32 (or float64) values as they are, or the float16 storage's
codes (:mod:`prt.transfer.compact`: ``uint16`` half bits, a ``float32`` power-of-two scale per row) as the
float32 the decoded rows hold, ``float32(half(code)) * scale``: exact, so a kernel gives the same bits on the
codes as on their decoded rows. Each kernel is compiled once per value type."""
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic, overload


@intrinsic
def h2f(typingctx, x):
    """A stored transfer value as float32: a float32 as it is, or the IEEE half whose bits are the uint16
    ``x`` by an LLVM ``fpext half to float``, which the vectoriser turns into the SIMD half-to-float
    instruction (F16C ``vcvtph2ps``) where the CPU has it. Exact for every half."""
    if x == types.float32:
        return types.float32(x), lambda context, builder, signature, args: args[0]
    if x != types.uint16:
        return None

    def codegen(context, builder, signature, args):
        return builder.fpext(builder.bitcast(args[0], ir.HalfType()), ir.FloatType())

    return types.float32(types.uint16), codegen


def value(data, j, s):  # pragma: no cover - replaced inside jitted code by the overload below
    """``data[j]`` as the decoded rows hold it: float values as they are; float16 codes as
    ``float32(half(code)) * s`` (``s`` the row's scale, :func:`row_scale`)."""
    raise NotImplementedError("value() is for numba kernels")


@overload(value, inline="always")
def _value(data, j, s):
    if data.dtype == types.uint16:
        return lambda data, j, s: h2f(data[j]) * s
    return lambda data, j, s: data[j]


def row_scale(scale, r):  # pragma: no cover - replaced inside jitted code by the overload below
    """Row ``r``'s scale: ``scale[r]``, or 1 when ``scale`` is empty (float32 rows carry none)."""
    raise NotImplementedError("row_scale() is for numba kernels")


@overload(row_scale, inline="always")
def _row_scale(scale, r):
    return lambda scale, r: scale[r] if scale.shape[0] else np.float32(1.0)


def work_buffers(data, n):  # pragma: no cover - replaced inside jitted code by the overload below
    """Three scratch arrays ``(n,), (n,), (64,)`` of the type :func:`value` returns (float32 for codes)."""
    raise NotImplementedError("work_buffers() is for numba kernels")


@overload(work_buffers)
def _work_buffers(data, n):
    if data.dtype == types.uint16:
        return lambda data, n: (np.empty(n, np.float32), np.zeros(n, np.float32), np.empty(64, np.float32))
    return lambda data, n: (np.empty(n, data.dtype), np.zeros(n, data.dtype), np.empty(64, data.dtype))
