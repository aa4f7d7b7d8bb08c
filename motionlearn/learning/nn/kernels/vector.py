"""A lane-vector type for numba, the few operations the update rule needs, and its exponential.

numba has no vector types of its own; ``SimdVector`` is one (an LLVM ``<W x double|float>``
value). Every operation is one IEEE operation per lane (no fast-math, no FMA contraction), so
a lane computes exactly what one-lane code computes; with W = 1 it *is* the scalar code. The
IR is target-independent LLVM: it compiles for any CPU numba supports (on x86 with AVX2 a
4 x float64 vector is one register, elsewhere LLVM splits it). The one x86-only piece, the
MXCSR flush-to-zero switch of the float32 options, lives in ``fpenv``.

Loads and stores carry scoped-noalias metadata by *role*: each role is one distinct array of a
kernel (``PARAMS``, ``VELOCITY``, ...), so LLVM keeps values in registers across stores to the
other arrays. A role's name says which array it is; two arrays of one kernel never share one.
"""

from __future__ import annotations

import math
import operator

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic, models, overload, register_model

# --------------------------------------------------------------------- alias roles
# Each array a kernel reads or writes with vector loads and stores has one role.
PARAMS = 0  # the lanes' parameters
VELOCITY = 1  # their momentum buffers
INPUT = 2  # the pattern's inputs
TARGET = 3  # the pattern's targets
SUM1 = 4  # a1: first hidden layer's weighted sums
ACT1 = 5  # z1: its activations
BACK1 = 6  # the back-propagated sums of delta_1
SUM2 = 7  # a2
ACT2 = 8  # z2
DELTA2 = 9  # delta_2
ERROR = 10  # the epoch's error sum, per lane
SCRATCH = 11  # anything else (tests)
ROLES = 12


class SimdVector(types.Type):
    def __init__(self, dtype, width):
        self.dtype = dtype
        self.width = width
        super().__init__(name=f"SimdVector({dtype} x {width})")


@register_model(SimdVector)
class _SimdVectorModel(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        elt = ir.DoubleType() if fe_type.dtype == types.float64 else ir.FloatType()
        super().__init__(dmm, fe_type, ir.VectorType(elt, fe_type.width))


def _alias_scope(builder, instr, role) -> None:
    mod = builder.module
    domain = mod.add_metadata([ir.MetaDataString(mod, "motionlearn.learning.nn.lanes")])
    scopes = [
        mod.add_metadata([ir.MetaDataString(mod, f"motionlearn.learning.nn.lanes.{k}"), domain]) for k in range(ROLES)
    ]
    instr.set_metadata("alias.scope", mod.add_metadata([scopes[role]]))
    instr.set_metadata("noalias", mod.add_metadata([s for k, s in enumerate(scopes) if k != role]))


def _literal(t):
    return t.literal_value if isinstance(t, types.IntegerLiteral) else None


def _vec_pointer(context, builder, aryty, ary, idx, vt):
    data = context.make_array(aryty)(context, builder, ary).data
    return builder.bitcast(builder.gep(data, [idx]), context.get_value_type(vt).as_pointer())


@intrinsic(prefer_literal=True)
def vload(typingctx, arr, idx, width, role):
    """arr[idx : idx + width] as a vector (width, role: literals)."""
    w, r = _literal(width), _literal(role)
    if w is None or r is None or not isinstance(arr, types.Array):
        return None
    vt = SimdVector(arr.dtype, w)

    def codegen(context, builder, signature, args):
        ld = builder.load(_vec_pointer(context, builder, arr, args[0], args[1], vt), align=arr.dtype.bitwidth // 8)
        _alias_scope(builder, ld, r)
        return ld

    return vt(arr, idx, width, role), codegen


@intrinsic(prefer_literal=True)
def vstore(typingctx, arr, idx, v, role):
    r = _literal(role)
    if r is None or not isinstance(v, SimdVector) or not isinstance(arr, types.Array) or arr.dtype != v.dtype:
        return None

    def codegen(context, builder, signature, args):
        st = builder.store(
            args[2], _vec_pointer(context, builder, arr, args[0], args[1], v), align=v.dtype.bitwidth // 8
        )
        _alias_scope(builder, st, r)
        return context.get_dummy_value()

    return types.void(arr, idx, v, role), codegen


@intrinsic(prefer_literal=True)
def vsplat(typingctx, x, like, width):
    """A vector of `width` copies of x, converted to the dtype of the array `like`."""
    w = _literal(width)
    if w is None or not isinstance(like, types.Array):
        return None
    vt = SimdVector(like.dtype, w)

    def codegen(context, builder, signature, args):
        val = context.cast(builder, args[0], signature.args[0], like.dtype)
        vec = builder.insert_element(ir.Constant(context.get_value_type(vt), ir.Undefined), val, ir.IntType(32)(0))
        return builder.shuffle_vector(vec, vec, ir.Constant(ir.VectorType(ir.IntType(32), w), [0] * w))

    return vt(x, like, width), codegen


@intrinsic
def vlane(typingctx, v, i):
    """Lane i of a vector, a scalar."""
    if not isinstance(v, SimdVector):
        return None

    def codegen(context, builder, signature, args):
        return builder.extract_element(args[0], context.cast(builder, args[1], signature.args[1], types.int32))

    return v.dtype(v, i), codegen


def _vector_binop(llvm_name):
    def typer(typingctx, a, b):
        if not (isinstance(a, SimdVector) and a == b):
            return None

        def codegen(context, builder, signature, args):
            return getattr(builder, llvm_name)(args[0], args[1])

        return a(a, b), codegen

    return intrinsic(typer)


_vadd, _vsub, _vmul, _vdiv = (_vector_binop(name) for name in ("fadd", "fsub", "fmul", "fdiv"))


@intrinsic
def vfma(typingctx, a, b, c):
    """a * b + c rounded once (llvm.fma): only in the "-fma" precision options."""
    if not (isinstance(a, SimdVector) and a == b == c):
        return None

    def codegen(context, builder, signature, args):
        vt = args[0].type
        name = f"llvm.fma.v{a.width}f{a.dtype.bitwidth}"
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vt, [vt, vt, vt]), name)
        return builder.call(fn, list(args))

    return a(a, b, c), codegen


@intrinsic
def _vneg(typingctx, a):
    if not isinstance(a, SimdVector):
        return None

    def codegen(context, builder, signature, args):
        return builder.fneg(args[0])

    return a(a), codegen


def _overload_vector_op(op, fn):
    @overload(op, inline="always")
    def _impl(a, b):
        if isinstance(a, SimdVector) and isinstance(b, SimdVector):
            return lambda a, b: fn(a, b)


for _op, _fn in ((operator.add, _vadd), (operator.sub, _vsub), (operator.mul, _vmul), (operator.truediv, _vdiv)):
    _overload_vector_op(_op, _fn)


@overload(operator.neg, inline="always")
def _overload_vector_neg(a):
    if isinstance(a, SimdVector):
        return lambda a: _vneg(a)


@njit(cache=True, inline="always")
def madd(a, b, c, fused):
    """a * b + c: c + a * b (two roundings), or fused (one rounding: the "-fma" options)."""
    if fused:
        return vfma(a, b, c)
    return c + a * b


# ------------------------------------------------------------------ the exponential

_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 split in two (Cody-Waite) so n * _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10


@intrinsic
def _f64_from_bits(typingctx, bits):
    """Reinterpret an int64 as a float64 (builds 2^n for the exponential)."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen


@njit(cache=True, inline="always")
def exp_nonpositive_scalar(x):
    """exp(x) for x <= 0, within 1 ulp of libm: the definition the vector exponential follows.

    libm's exp is a call that blocks vectorization. exp(x) = 2^n * exp(r), |r| <= ln2 / 2,
    exp(r) by a degree-13 Taylor polynomial (truncation < 1e-17) in Horner form. Below -708
    (where libm goes subnormal, then 0) it returns 0; NaN propagates. Plain IEEE arithmetic
    (no fast-math), so results do not depend on the libm version.
    """
    tiny = x < -708.0
    if tiny:
        x = -708.0  # keeps 2^n a normal number
    n = math.floor(x * _LOG2E + 0.5)
    r = (x - n * _LN2_HI) - n * _LN2_LO
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    return 0.0 if tiny else p * _f64_from_bits((np.int64(n) + 1023) << 52)


@njit(cache=True)
def exp_nonpositive(x):
    """The scalar exponential on an array (tests)."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        out[i] = exp_nonpositive_scalar(x[i])
    return out


# exp(x), x <= 0, per lane. float64: the very operations of exp_nonpositive_scalar (so lanes
# are bitwise equal to it). float32 (the "float32" precision options): the same scheme with
# float32 constants, a degree-7 Taylor polynomial (truncation < 6e-9 relative) and 0 below -87.
_EXP_SCHEMES = {
    types.float64: dict(
        tiny=-708.0, log2e=_LOG2E, hi=_LN2_HI, lo=_LN2_LO, bias=1023, shift=52, bits=64,
        coefs=[1.0 / math.factorial(k) for k in range(13, -1, -1)],
    ),
    types.float32: dict(
        tiny=-87.0, log2e=float(np.float32(_LOG2E)), hi=0.693359375, lo=-2.12194440e-4, bias=127, shift=23, bits=32,
        coefs=[float(np.float32(1.0 / math.factorial(k))) for k in range(7, -1, -1)],
    ),
}  # fmt: skip


def _vexp_codegen(x, fused: bool):
    scheme = _EXP_SCHEMES[x.dtype]

    def codegen(context, builder, signature, args):
        w = x.width
        elt = ir.DoubleType() if x.dtype == types.float64 else ir.FloatType()
        vt = ir.VectorType(elt, w)
        it = ir.VectorType(ir.IntType(scheme["bits"]), w)

        def c(value):
            return ir.Constant(vt, [value] * w)

        v = args[0]
        tiny = builder.fcmp_ordered("<", v, c(scheme["tiny"]))
        v = builder.select(tiny, c(scheme["tiny"]), v)
        floor = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(vt, [vt]), f"llvm.floor.v{w}f{scheme['bits']}"
        )
        fma = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(vt, [vt, vt, vt]), f"llvm.fma.v{w}f{scheme['bits']}"
        )

        def mul_add(a, b, addend):  # a * b + addend: two roundings, or one when fused
            return builder.call(fma, [a, b, addend]) if fused else builder.fadd(builder.fmul(a, b), addend)

        n_float = builder.call(floor, [mul_add(v, c(scheme["log2e"]), c(0.5))])
        if fused:
            r = mul_add(builder.fneg(n_float), c(scheme["lo"]), mul_add(builder.fneg(n_float), c(scheme["hi"]), v))
        else:
            r = builder.fsub(
                builder.fsub(v, builder.fmul(n_float, c(scheme["hi"]))), builder.fmul(n_float, c(scheme["lo"]))
            )
        p = c(scheme["coefs"][0])
        for coef in scheme["coefs"][1:]:
            p = mul_add(p, r, c(coef))
        # 2^n: n is an integral float with |n| < 2^(mantissa bits - 1), so n + 1.5 * 2^mantissa is exact
        # and its bits end in n (two's complement); (those bits + bias) << mantissa = the bits of 2^n.
        # The same 2^n as the scalar code's integer conversion, without a float -> int64 conversion
        # (AVX2 has none for vectors: it would be done lane by lane).
        shifted = builder.bitcast(builder.fadd(n_float, c(1.5 * 2.0 ** scheme["shift"])), it)
        bits = builder.shl(
            builder.add(shifted, ir.Constant(it, [scheme["bias"]] * w)), ir.Constant(it, [scheme["shift"]] * w)
        )
        result = builder.fmul(p, builder.bitcast(bits, vt))
        return builder.select(tiny, c(0.0), result)

    return codegen


@intrinsic
def _vexp_plain(typingctx, x):
    if not (isinstance(x, SimdVector) and x.dtype in _EXP_SCHEMES):
        return None
    return x(x), _vexp_codegen(x, fused=False)


@intrinsic
def _vexp_fused(typingctx, x):
    """The same scheme with every multiply-add fused (the "-fma" options)."""
    if not (isinstance(x, SimdVector) and x.dtype in _EXP_SCHEMES):
        return None
    return x(x), _vexp_codegen(x, fused=True)


@njit(cache=True, inline="always")
def vexp(x, fused):
    """exp(x), x <= 0, per lane (fused: the "-fma" options' scheme)."""
    if fused:
        return _vexp_fused(x)
    return _vexp_plain(x)


@njit(cache=True)
def vector_exp_nonpositive(x):
    """The kernels' vector exponential on an array (tests): float64 lanes are exp_nonpositive's bits."""
    out = np.empty_like(x)
    n = x.shape[0] // 8 * 8
    for i in range(0, n, 8):
        vstore(out, i, vexp(vload(x, i, 8, INPUT), False), SCRATCH)
    for i in range(n, x.shape[0]):
        out[i] = vlane(vexp(vload(x, i, 1, INPUT), False), 0)
    return out
