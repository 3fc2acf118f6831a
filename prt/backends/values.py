"""Reading a stored transfer value inside the numba kernels, whatever the stored format (imported lazily by
the kernel modules, like numba itself): float32 (or float64) values as they are, or the float16 storage's
codes (:mod:`prt.transfer.compact`: ``uint16`` half bits, a ``float32`` power-of-two scale per row) as the
float32 the decoded rows hold, ``float32(half(code)) * scale``: exact, so a kernel gives the same bits on the
codes as on their decoded rows. Each kernel is compiled once per value type."""
import functools

import numpy as np
from llvmlite import ir
from numba import types
from numba import njit
from numba.extending import intrinsic, overload


@functools.cache
def native_half() -> bool:
    """Whether the CPU numba compiles for converts halves in hardware, so ``fpext half to float`` is one
    instruction: x86 with F16C in numba's target features (``NUMBA_CPU_NAME=generic``, used for portable caches,
    or a CPU without F16C has none: there LLVM would call a half-conversion routine the JIT does not provide,
    and the process would crash), or 64-bit ARM (always). Asked when a kernel is typed, never at import."""
    import llvmlite.binding as ll
    from numba.core.registry import cpu_target

    triple = ll.get_process_triple()
    if triple.startswith(("aarch64", "arm64")):
        return True
    if not triple.startswith(("x86_64", "i386", "i686")):
        return False
    features = getattr(cpu_target.target_context.codegen(), "_tm_features", "") or ""
    return "+f16c" in features.split(",")


@intrinsic
def _fpext_half(typingctx, x):
    """The IEEE half whose bits are the uint16 ``x`` as float32, by LLVM's ``fpext half to float`` (the SIMD
    half-to-float instruction, F16C ``vcvtph2ps``, once vectorised). Only where :func:`native_half`."""
    if x != types.uint16:
        return None

    def codegen(context, builder, signature, args):
        return builder.fpext(builder.bitcast(args[0], ir.HalfType()), ir.FloatType())

    return types.float32(types.uint16), codegen


@intrinsic
def _f32_from_bits(typingctx, x):
    """The float32 whose bits are the low 32 bits of the integer ``x``."""
    if not isinstance(x, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        v = args[0]
        if v.type.width != 32:
            v = builder.trunc(v, ir.IntType(32))
        return builder.bitcast(v, ir.FloatType())

    return types.float32(x), codegen


def half_bits_to_float(h):  # pragma: no cover - jitted
    """The half whose bits are ``h`` (uint16) as float32 by integer arithmetic (the path of CPUs without
    :func:`native_half`): exact for every half, NaN payloads kept. Normal halves and infinities/NaNs move their
    exponent and mantissa bits into place (the exponent rebiased by 112, twice for the all-ones exponent);
    subnormals and zeros are ``mantissa * 2^-24`` (exact in float32) with the sign."""
    u = np.uint32(h)
    sign = (u & np.uint32(0x8000)) << np.uint32(16)
    em = u & np.uint32(0x7FFF)
    if em < np.uint32(0x400):
        v = np.float32(em) * np.float32(5.9604644775390625e-08)
        return -v if sign else v
    bits = sign | ((em << np.uint32(13)) + np.uint32(0x38000000))
    if em >= np.uint32(0x7C00):
        bits += np.uint32(0x38000000)
    return _f32_from_bits(bits)


_half_bits_to_float = njit(cache=True, nogil=True)(half_bits_to_float)


def h2f(x):  # pragma: no cover - replaced inside jitted code by the overload below
    """A stored transfer value as float32: a float32 as it is, or the IEEE half whose bits are the uint16
    ``x``: by the hardware conversion where the CPU has it (:func:`native_half`; the vectoriser turns it into
    ``vcvtph2ps``), else by integer arithmetic (:func:`half_bits_to_float`). Exact for every half, either way."""
    raise NotImplementedError("h2f() is for numba kernels")


@overload(h2f, inline="always")
def _h2f(x):
    if x == types.float32:
        return lambda x: x
    if x != types.uint16:
        return None
    if native_half():
        return lambda x: _fpext_half(x)
    return lambda x: _half_bits_to_float(x)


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


@intrinsic
def axpy4(typingctx, acc, r, l, x):
    """``acc[r, :] += l * x`` for a C-contiguous ``acc (m, 4) float32``, ``l`` a 4-tuple of float32 and ``x``
    float32, as one four-lane multiply-add (LLVM ``<4 x float>``: one SIMD load, FMA and store where the
    compiler would emit four scalar ones). ``r`` is not checked: the caller's rows are in range."""
    if not (isinstance(acc, types.Array) and acc.ndim == 2 and acc.dtype == types.float32 and acc.layout == "C"):
        return None
    if not (isinstance(l, types.UniTuple) and l.count == 4 and l.dtype == types.float32 and x == types.float32):
        return None
    if not isinstance(r, types.Integer):
        return None
    widen = "sext" if r.signed else "zext"

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        f4 = ir.VectorType(ir.FloatType(), 4)
        i64 = ir.IntType(64)
        r64 = getattr(builder, widen)(args[1], i64) if args[1].type.width < 64 else args[1]
        row = builder.mul(r64, ir.Constant(i64, 4))
        ptr = builder.bitcast(builder.gep(ary.data, [row]), f4.as_pointer())
        lv = ir.Constant(f4, None)
        xv = ir.Constant(f4, None)
        for k in range(4):
            lv = builder.insert_element(lv, builder.extract_value(args[2], k), ir.Constant(ir.IntType(32), k))
            xv = builder.insert_element(xv, args[3], ir.Constant(ir.IntType(32), k))
        old = builder.load(ptr, align=4)
        new = builder.fadd(old, builder.fmul(lv, xv, flags=("contract",)), flags=("contract",))
        builder.store(new, ptr, align=4)
        return context.get_dummy_value()

    return types.void(acc, r, l, x), codegen


@intrinsic
def fetch_add(typingctx, counter, step):
    """``counter[0] += step`` as one atomic read-modify-write (LLVM ``atomicrmw add``, sequentially
    consistent), returning the value before: threads running one kernel call each take work items from a
    shared ``counter (1,) int64`` without going back to Python (a claim through the interpreter waits for
    the GIL's hand-over, tens of microseconds on a busy machine)."""
    if not (isinstance(counter, types.Array) and counter.ndim == 1 and counter.dtype == types.int64):
        return None
    if not isinstance(step, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        i64 = ir.IntType(64)
        s = args[1]
        if s.type.width < 64:
            s = builder.sext(s, i64) if signature.args[1].signed else builder.zext(s, i64)
        return builder.atomic_rmw("add", ary.data, s, "seq_cst")

    return types.int64(counter, step), codegen


def widen(x, like):  # pragma: no cover - replaced inside jitted code by the overload below
    """``x`` in the element type of the array ``like`` (a kernel's output): float64 exactly (a float32 taken
    to float64), or float32 as it is (``x`` float32 there)."""
    raise NotImplementedError("widen() is for numba kernels")


@overload(widen, inline="always")
def _widen(x, like):
    if like.dtype == types.float32:
        return lambda x, like: np.float32(x)
    return lambda x, like: np.float64(x)

