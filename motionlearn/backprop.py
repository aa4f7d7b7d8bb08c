"""Training engine for the per-joint networks (MODEL.md section 3, level 1b).

Torch-free at run time: the faithful trainer is a numba kernel over flat
float64 arrays; ``train_reference`` is a plain numpy per-pattern loop of the
same update (clear, slow, used by the tests and the benchmark); the
"torch-batch" trainer (imports torch lazily) is an optional, non-faithful
full-batch Adam.

Parameter layout (``NetworkState.params``), joint after joint, each joint::

    W1 [h1, n_in]  row-major (torch nn.Linear layout: [out, in])
    b1 [h1]
    W2 [h2, h1]
    b2 [h2]
    W3 [1, h2]     the linear output neuron
    b3 [1]

with ``n_in = 2`` (independent) or ``2 + k`` for joint k (dependent: inputs
``r/V_m, phi/180, u_0 .. u_(k-1)``). No padding: ``offsets[k]`` is where joint
k starts. Initialization draws the whole flat vector with one
``rng.uniform(-init_range, init_range, size)`` call, i.e. in exactly this
layout order (joint 0's W1 row by row, b1, W2, b2, W3, b3, then joint 1 ...).
``velocity`` has the same layout and holds the previous weight change of the
momentum rule; it is only maintained when ``momentum > 0``.

Update rule (online, one update per pattern, patterns in set order), with
``g(a) = exp(-a^2 / (2 sigma^2))``, ``g'(a) = -a / sigma^2 * g(a)``,
``err = target - y``::

    delta_out = err
    delta_2[j] = g'(a2[j]) * W3[j] * delta_out
    delta_1[i] = g'(a1[i]) * sum_j W2[j, i] * delta_2[j]
    dw = lr * delta * input + momentum * previous_dw;  w += dw   (biases: input 1)

"textbook": all deltas from the pre-update weights (plain gradient descent on
``0.5 * err^2``). "library": layer by layer from the output, each layer is
updated before the deltas of the layer below are computed from it (so
delta_2 uses the updated W3 and delta_1 the updated W2).

Choices where MODEL.md is silent ([assumption], all shared by the kernel
and the reference):

- An epoch presents the patterns in set (insertion) order, no shuffling.
- "during-epoch" error = mean of each pattern's 0.5 err^2 from its forward
  pass just before its update; "after-epoch" = one extra forward pass.
- Stop after an epoch once the error is strictly below ``error_limit``, or
  after ``max_iterations`` epochs of this call: a call always runs at least
  one epoch (even on a set already learned), and the budget is per call.
  An empty set runs 0 epochs and counts as converged (error 0).
- Joints train one after the other, each with its own stop; ``epochs`` per
  joint is reported.
- The momentum term applies to biases too; ``velocity`` persists across
  calls (it is not part of the torch state_dict).
- Dependent structure, ``dependent_inputs="network"``: joint k trains on the
  outputs of the nets 0..k-1 *after* their training in the same call
  (chained, as at execution time); "haea" feeds the given commands.
- Sums run in a fixed order (bias, then inputs in index order); no fast-math.
  The kernel's exp is a polynomial within 1 ulp of libm (see
  ``_exp_nonpositive``), so kernel and reference agree to ~1e-15 per step,
  not bit for bit.

Compiled kernels (docs/benchmarks.md has the measurements). The faithful
float64 rule runs on explicit-SIMD kernels by default (``faithful_kernel =
"simd"``): the joints of a call in the lanes of 256-bit vectors while two or
more of them train, then each remaining joint alone on a kernel vectorized
over its hidden units. Both do the scalar kernel's operations in its order
(no fused multiply-adds), so they give its numbers bit for bit; the scalar
kernel (``_train_kernel``) stays for chaining (``dependent_inputs="network"``),
``predict`` and comparison (``faithful_kernel = "scalar"``). Named, non-default
options change the rounding: ``NetworkSpec.precision``
"float32", "float64-fma", "float32-fma" (``PRECISIONS``). ``TrainingEngine``
trains the joints of many independent calls (several runs) in the lanes of
one kernel, refilling lanes as jobs stop: each call's result equals
``train``'s, bit for bit.
"""

from __future__ import annotations

import math
import operator
import platform
from dataclasses import dataclass, field

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic, models, overload, register_model

from motionlearn.spec import NetworkSpec

__all__ = [
    "NetworkState",
    "TrainReport",
    "train",
    "train_reference",
    "predict",
    "predict_reference",
    "reference_step",
    "TrainingEngine",
    "PRECISIONS",
]


# ----------------------------------------------------------------- the state


def joint_inputs(joints: int, structure: str) -> np.ndarray:
    """Input width of every joint's network: 2, or 2 + k in the dependent structure."""
    if structure == "dependent":
        return 2 + np.arange(joints, dtype=np.int64)
    return np.full(joints, 2, dtype=np.int64)


def joint_size(n_in: int, h1: int, h2: int) -> int:
    return h1 * n_in + h1 + h2 * h1 + h2 + h2 + 1


@dataclass(eq=False)
class NetworkState:
    """Every joint's parameters and momentum buffers as flat float64 arrays (layout: module doc)."""

    joints: int
    hidden: tuple[int, int]
    sigma: float
    structure: str
    params: np.ndarray
    velocity: np.ndarray
    in_features: np.ndarray = field(init=False)
    offsets: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        h1, h2 = self.hidden
        self.hidden = (int(h1), int(h2))
        self.in_features = joint_inputs(self.joints, self.structure)
        sizes = [joint_size(int(n), h1, h2) for n in self.in_features]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        total = int(self.offsets[-1])
        for name in ("params", "velocity"):
            arr = getattr(self, name)
            if arr.shape != (total,) or arr.dtype != np.float64 or not arr.flags.c_contiguous:
                raise ValueError(f"{name} must be a contiguous float64 vector of {total} values, got {arr.shape}")

    @classmethod
    def zeros(cls, joints: int, spec: NetworkSpec) -> NetworkState:
        total = sum(joint_size(int(n), *spec.hidden) for n in joint_inputs(joints, spec.structure))
        return cls(joints, spec.hidden, spec.sigma, spec.structure, np.zeros(total), np.zeros(total))

    @classmethod
    def init(cls, rng: np.random.Generator, joints: int, spec: NetworkSpec) -> NetworkState:
        """U(-init_range, init_range) weights, drawn in layout order in one call; zero velocity."""
        state = cls.zeros(joints, spec)
        state.params[:] = rng.uniform(-spec.init_range, spec.init_range, state.params.size)
        return state

    def copy(self) -> NetworkState:
        return NetworkState(
            self.joints, self.hidden, self.sigma, self.structure, self.params.copy(), self.velocity.copy()
        )

    def layers(self, k: int, which: str = "params") -> tuple[np.ndarray, ...]:
        """Views (W1, b1, W2, b2, W3, b3) of joint k's parameters (or velocity), shaped like torch's."""
        flat = getattr(self, which)[self.offsets[k] : self.offsets[k + 1]]
        n_in, (h1, h2) = int(self.in_features[k]), self.hidden
        shapes = [(h1, n_in), (h1,), (h2, h1), (h2,), (1, h2), (1,)]
        out, pos = [], 0
        for shape in shapes:
            size = int(np.prod(shape))
            out.append(flat[pos : pos + size].reshape(shape))
            pos += size
        return tuple(out)

    def check(self, spec: NetworkSpec) -> None:
        """The architecture in ``spec`` must be this state's (training options may differ)."""
        if (tuple(spec.hidden), spec.structure) != (self.hidden, self.structure):
            raise ValueError(
                f"state is hidden {self.hidden}, {self.structure}; "
                f"spec asks hidden {tuple(spec.hidden)}, {spec.structure}"
            )
        if spec.sigma != self.sigma:
            raise ValueError(f"state has sigma {self.sigma}, spec {spec.sigma}")


@dataclass
class TrainReport:
    """Per joint: epochs used in this call, final epoch error, whether it fell below e_NN."""

    epochs: np.ndarray  # int64[joints]
    error: np.ndarray  # float64[joints]
    converged: np.ndarray  # bool[joints]

    @property
    def all_converged(self) -> bool:
        return bool(self.converged.all())


# ------------------------------------------------------------ compiled kernel


@intrinsic
def _f64_from_bits(typingctx, bits):
    """Reinterpret an int64 as a float64 (builds 2^n for the exponential)."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen


_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 split in two (Cody-Waite) so n * _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10


@njit(cache=True, inline="always")
def _exp_nonpositive(x):
    """exp(x) for x <= 0, within 1 ulp of libm, branch-free so the activation loops vectorize.

    libm's exp is a call that blocks vectorization (~40 % of a pattern update
    with it). exp(x) = 2^n * exp(r), |r| <= ln2 / 2, exp(r) by a degree-13
    Taylor polynomial (truncation < 1e-17) in Horner form. Below -708 (where
    libm goes subnormal, then 0) it returns 0; NaN propagates. Plain IEEE
    arithmetic (no fast-math), so results do not depend on the libm version.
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
    """The kernel's exponential on an array (for tests)."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        out[i] = _exp_nonpositive(x[i])
    return out


# Pass kinds of _passes: an online-update epoch, an error-only pass (the
# "after-epoch" measure), a pass writing the outputs (chaining, predict).
_UPDATE, _EVALUATE, _OUTPUT, _DONE = 0, 1, 2, 3


@njit(cache=True, inline="always")
def _passes(P, V, o, n_in, h1, h2, X, t, out, lr, mom, use_mom, library, after_epoch, error_limit, max_epochs,
            write_out, inv_s2, a1, z1, a2, z2, d2, acc):  # fmt: skip
    """All passes of one joint's net over its set: epochs until error < error_limit or max_epochs.

    One body holds the forward pass and the update so the hot loop calls no
    function taking arrays (inlined array calls cost reference counting per
    pattern, ~1.5x); the branches on ``use_mom`` and ``library`` are
    loop-invariant and cost little (compile-time specializations measured
    within noise and doubled the compile time). Returns (epochs, error,
    converged); with ``write_out`` a last pass writes the outputs to ``out``.
    """
    n = X.shape[0]
    neg_half_inv_s2 = -0.5 * inv_s2
    ow1 = o  # offsets of W1, b1, W2, b2, W3, b3 in P (module doc)
    ob1 = ow1 + h1 * n_in
    ow2 = ob1 + h1
    ob2 = ow2 + h2 * h1
    ow3 = ob2 + h2
    ob3 = ow3 + h2
    epochs = 0
    err = 0.0
    converged = n == 0
    kind = _UPDATE if (n > 0 and max_epochs > 0) else (_OUTPUT if write_out else _DONE)
    while kind != _DONE:
        total = 0.0
        for p in range(n):
            # forward: sums in a fixed order (bias, then inputs in order);
            # the activations have loops of their own so they vectorize
            for i in range(h1):
                s = P[ob1 + i]
                row = ow1 + i * n_in
                for c in range(n_in):
                    s += P[row + c] * X[p, c]
                a1[i] = s
            for i in range(h1):
                z1[i] = _exp_nonpositive(a1[i] * a1[i] * neg_half_inv_s2)
            for j in range(h2):
                s = P[ob2 + j]
                row = ow2 + j * h1
                for i in range(h1):
                    s += P[row + i] * z1[i]
                a2[j] = s
            for j in range(h2):
                z2[j] = _exp_nonpositive(a2[j] * a2[j] * neg_half_inv_s2)
            y = P[ob3]
            for j in range(h2):
                y += P[ow3 + j] * z2[j]
            d_out = t[p] - y
            total += 0.5 * d_out * d_out
            if kind == _OUTPUT:
                out[p] = y
            if kind != _UPDATE:
                continue
            # output neuron; delta_2 from its old (textbook) or new (library) weights
            g = lr * d_out
            for j in range(h2):
                w = P[ow3 + j]
                dw = g * z2[j]
                if use_mom:
                    dw += mom * V[ow3 + j]
                    V[ow3 + j] = dw
                wn = w + dw
                P[ow3 + j] = wn
                if library:
                    w = wn
                d2[j] = (-a2[j] * inv_s2 * z2[j]) * w * d_out
            dw = g
            if use_mom:
                dw += mom * V[ob3]
                V[ob3] = dw
            P[ob3] += dw
            # second hidden layer, fused with the back-propagated sums of delta_1 (j in order)
            for i in range(h1):
                acc[i] = 0.0
            for j in range(h2):
                dj = d2[j]
                g = lr * dj
                row = ow2 + j * h1
                for i in range(h1):
                    w = P[row + i]
                    dw = g * z1[i]
                    if use_mom:
                        dw += mom * V[row + i]
                        V[row + i] = dw
                    wn = w + dw
                    P[row + i] = wn
                    if library:
                        w = wn
                    acc[i] += w * dj
                dw = g
                if use_mom:
                    dw += mom * V[ob2 + j]
                    V[ob2 + j] = dw
                P[ob2 + j] += dw
            # first hidden layer
            for i in range(h1):
                g = lr * ((-a1[i] * inv_s2 * z1[i]) * acc[i])
                row = ow1 + i * n_in
                for c in range(n_in):
                    dw = g * X[p, c]
                    if use_mom:
                        dw += mom * V[row + c]
                        V[row + c] = dw
                    P[row + c] += dw
                dw = g
                if use_mom:
                    dw += mom * V[ob1 + i]
                    V[ob1 + i] = dw
                P[ob1 + i] += dw
        if kind == _OUTPUT:
            break
        if kind == _UPDATE:
            epochs += 1
            if after_epoch:
                kind = _EVALUATE
                continue
        err = total / n
        converged = err < error_limit
        if converged or epochs >= max_epochs:
            kind = _OUTPUT if write_out else _DONE
        else:
            kind = _UPDATE
    return epochs, err, converged


@njit(cache=True)
def _fill_inputs(X, inputs, U, k):
    """X = inputs | U[:, :k]: joint k's input rows (the first n_in - 2 upstream commands)."""
    n = inputs.shape[0]
    n_in = X.shape[1]
    for p in range(n):
        X[p, 0] = inputs[p, 0]
        X[p, 1] = inputs[p, 1]
        for c in range(2, n_in):
            X[p, c] = U[p, c - 2]


@njit(cache=True, nogil=True)
def _train_kernel(P, V, offsets, in_features, h1, h2, inputs, U, targets, lr, mom, library, after_epoch,
                  error_limit, max_epochs, sigma, chain, outputs, epochs_out, error_out, converged_out):  # fmt: skip
    """Train every joint's net in joint order; each stops on its own (error < limit or max epochs).

    Joint k's inputs are ``inputs | U[:, :k]``. With ``chain``, U[:, k] is
    overwritten by joint k's outputs (after its training) before joint k+1
    runs; ``outputs`` (shape [n, joints], or [0, 0] for none) receives every
    joint's final outputs. ``max_epochs = 0`` trains nothing: that is predict.
    """
    n = inputs.shape[0]
    joints = in_features.shape[0]
    inv_s2 = 1.0 / (sigma * sigma)
    a1 = np.empty(h1)
    z1 = np.empty(h1)
    acc = np.empty(h1)
    a2 = np.empty(h2)
    z2 = np.empty(h2)
    d2 = np.empty(h2)
    t = np.zeros(n)
    out = np.empty(n)
    want_outputs = outputs.shape[0] == n and outputs.shape[1] == joints and n > 0
    for k in range(joints):
        X = np.empty((n, in_features[k]))  # contiguous rows: inputs | upstream commands
        _fill_inputs(X, inputs, U, k)
        if max_epochs > 0:
            t[:] = targets[:, k]
        write_out = want_outputs or (chain and k + 1 < joints)
        epochs_out[k], error_out[k], converged_out[k] = _passes(
            P, V, offsets[k], X.shape[1], h1, h2, X, t, out, lr, mom, mom != 0.0, library, after_epoch,
            error_limit, max_epochs, write_out, inv_s2, a1, z1, a2, z2, d2, acc,
        )  # fmt: skip
        if chain and k + 1 < joints:
            U[:, k] = out
        if want_outputs:
            outputs[:, k] = out


# ------------------------------------------------------- explicit SIMD layer
#
# numba has no vector types of its own; SimdVector is one (an LLVM
# <W x double|float> value) with the few intrinsics the kernels below need.
# Every operation is one IEEE operation per lane (no fast-math, no FMA
# contraction), so a lane computes exactly what the scalar code computes.
# Loads and stores carry scoped-noalias metadata by "role" (each role is a
# distinct array in a kernel), so LLVM keeps values in registers across
# stores to other arrays.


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


_ROLES = 12  # alias roles in use: see the kernels


def _alias_scope(builder, instr, role) -> None:
    mod = builder.module
    domain = mod.add_metadata([ir.MetaDataString(mod, "motionlearn.backprop.simd")])
    scopes = [mod.add_metadata([ir.MetaDataString(mod, f"motionlearn.backprop.simd.{k}"), domain]) for k in range(_ROLES)]
    instr.set_metadata("alias.scope", mod.add_metadata([scopes[role]]))
    instr.set_metadata("noalias", mod.add_metadata([s for k, s in enumerate(scopes) if k != role]))


def _literal(t):
    return t.literal_value if isinstance(t, types.IntegerLiteral) else None


def _vec_pointer(context, builder, aryty, ary, idx, vt):
    data = context.make_array(aryty)(context, builder, ary).data
    return builder.bitcast(builder.gep(data, [idx]), context.get_value_type(vt).as_pointer())


@intrinsic(prefer_literal=True)
def _vload(typingctx, arr, idx, width, role):
    """arr[idx : idx + width] as a vector (role: the array's alias role, a literal)."""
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
def _vstore(typingctx, arr, idx, v, role):
    r = _literal(role)
    if r is None or not isinstance(v, SimdVector) or not isinstance(arr, types.Array) or arr.dtype != v.dtype:
        return None

    def codegen(context, builder, signature, args):
        st = builder.store(args[2], _vec_pointer(context, builder, arr, args[0], args[1], v), align=v.dtype.bitwidth // 8)
        _alias_scope(builder, st, r)
        return context.get_dummy_value()

    return types.void(arr, idx, v, role), codegen


@intrinsic(prefer_literal=True)
def _vsplat(typingctx, x, like, width):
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
def _vlane(typingctx, v, i):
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
def _vfma(typingctx, a, b, c):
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


# exp(x), x <= 0, per lane. float64: the very operations of _exp_nonpositive
# (so lanes are bitwise equal to it). float32 (the "float32" precision
# option): the same scheme with float32 constants, a degree-7 Taylor
# polynomial (truncation < 6e-9 relative) and 0 below -87 (2^n stays normal).
_EXP_SCHEMES = {
    types.float64: dict(
        tiny=-708.0, log2e=_LOG2E, hi=_LN2_HI, lo=_LN2_LO, bias=1023, shift=52, bits=64,
        coefs=[1.0 / math.factorial(k) for k in range(13, -1, -1)],
    ),
    types.float32: dict(
        tiny=-87.0, log2e=float(np.float32(_LOG2E)), hi=0.693359375, lo=-2.12194440e-4, bias=127, shift=23, bits=32,
        coefs=[float(np.float32(1.0 / math.factorial(k))) for k in range(7, -1, -1)],
    ),
}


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
        n_int = builder.fptosi(n_float, it)  # the scalar code goes through an integer too: exact here
        n_float = builder.sitofp(n_int, vt)
        if fused:
            r = mul_add(builder.fneg(n_float), c(scheme["lo"]), mul_add(builder.fneg(n_float), c(scheme["hi"]), v))
        else:
            r = builder.fsub(builder.fsub(v, builder.fmul(n_float, c(scheme["hi"]))), builder.fmul(n_float, c(scheme["lo"])))
        p = c(scheme["coefs"][0])
        for coef in scheme["coefs"][1:]:
            p = mul_add(p, r, c(coef))
        bits = builder.shl(builder.add(n_int, ir.Constant(it, [scheme["bias"]] * w)), ir.Constant(it, [scheme["shift"]] * w))
        result = builder.fmul(p, builder.bitcast(bits, vt))
        return builder.select(tiny, c(0.0), result)

    return codegen


@intrinsic
def _vexp_nonpositive(typingctx, x):
    if not (isinstance(x, SimdVector) and x.dtype in _EXP_SCHEMES):
        return None
    return x(x), _vexp_codegen(x, fused=False)


@intrinsic
def _vexp_nonpositive_fused(typingctx, x):
    """The same scheme with every multiply-add fused (the "-fma" options)."""
    if not (isinstance(x, SimdVector) and x.dtype in _EXP_SCHEMES):
        return None
    return x(x), _vexp_codegen(x, fused=True)


@njit(cache=True)
def simd_exp_nonpositive(x):
    """The SIMD kernels' exponential on an array (tests): float64 lanes are _exp_nonpositive's bits."""
    out = np.empty_like(x)
    n = x.shape[0] // 8 * 8
    for i in range(0, n, 8):
        _vstore(out, i, _vexp_nonpositive(_vload(x, i, 8, 0)), 1)
    for i in range(n, x.shape[0]):
        tail = np.zeros(8, x.dtype)
        tail[0] = x[i]
        out[i] = _vlane(_vexp_nonpositive(_vload(tail, 0, 8, 0)), 0)
    return out


# ------------------------------------------------- the SIMD faithful kernels
#
# Two kernels, both the per-pattern rule of _passes operation for operation:
#
# "lockstep": the nets of several joints (of one call) in the lanes of a
#   vector, one lane per joint, all on the same pattern at the same time.
#   Layout: parameter q of lane l at PL[q * W + l] (joint layout, W1 padded to
#   NIN = the group's widest input with zero columns: zero inputs add exact
#   zeros at the end of the sums and never move the padding weights). Joints
#   stop on their own: a finished lane's parameters are copied out at that
#   epoch boundary, the lane keeps computing, unused. With one lane left the
#   kernel returns and the "single" kernel finishes that joint.
# "single": one net, vectorized over hidden units (lanes padded with zero
#   units whose activation is masked to 0). Layout: W1 transposed, W2 both
#   row-major (backward sums, j in order) and transposed (forward sums, i in
#   order): both copies get the same dw = (lr delta_2[j]) z1[i].
#
# Sums keep their order (bias, then inputs in index order) and no operation is
# fused, so float64 results are the scalar kernel's, bit for bit (sign of an
# exact zero aside). Hidden sizes in _SPECIALIZED are compile-time constants
# (loops unroll, offsets fold); other sizes use a generic build.

_SPECIALIZED = {(4, 4), (6, 6), (8, 8), (10, 10)}
_F64_LANES, _F32_LANES = 4, 8  # 256-bit vectors (AVX2; 512-bit measured slower here)
_LOCK_ROLES = dict(P=0, V=1, X=2, T=3, A1=4, Z1=5, ACC=6, A2=7, Z2=8, D2=9)


@njit(cache=True)
def _lane_in(PL, VL, W, lane, P, V, o, n_in, NIN, h1, h2):
    """Joint at P[o:] (n_in inputs) into lane `lane` of the padded interleaved layout."""
    src, dst = o, 0
    for i in range(h1):
        for c in range(NIN):
            if c < n_in:
                PL[dst * W + lane] = P[src]
                VL[dst * W + lane] = V[src]
                src += 1
            dst += 1
    for q in range(h1 + h2 * h1 + h2 + h2 + 1):
        PL[(dst + q) * W + lane] = P[src + q]
        VL[(dst + q) * W + lane] = V[src + q]


@njit(cache=True)
def _lane_out(PL, VL, W, lane, P, V, o, n_in, NIN, h1, h2):
    src, dst = 0, o
    for i in range(h1):
        for c in range(NIN):
            if c < n_in:
                P[dst] = PL[src * W + lane]
                V[dst] = VL[src * W + lane]
                dst += 1
            src += 1
    for q in range(h1 + h2 * h1 + h2 + h2 + 1):
        P[dst + q] = PL[(src + q) * W + lane]
        V[dst + q] = VL[(src + q) * W + lane]


_X86 = platform.machine().lower() in ("x86_64", "amd64")


@intrinsic
def _mxcsr_swap(typingctx, new_bits, set_bits):
    """x86 MXCSR: when set_bits, OR new_bits in; returns the previous value (restore it with _mxcsr_load)."""
    sig = types.int32(types.int32, types.boolean)

    def codegen(context, builder, signature, args):
        i32, i8p = ir.IntType(32), ir.IntType(8).as_pointer()
        slot = cgutils.alloca_once(builder, i32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p])
        store = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse.stmxcsr")
        load = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse.ldmxcsr")
        builder.call(store, [builder.bitcast(slot, i8p)])
        old = builder.load(slot)
        with builder.if_then(args[1]):
            builder.store(builder.or_(old, args[0]), slot)
            builder.call(load, [builder.bitcast(slot, i8p)])
        return old

    return sig, codegen


@intrinsic
def _mxcsr_load(typingctx, value):
    sig = types.void(types.int32)

    def codegen(context, builder, signature, args):
        i8p = ir.IntType(8).as_pointer()
        slot = cgutils.alloca_once_value(builder, args[0])
        load = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p]), "llvm.x86.sse.ldmxcsr")
        builder.call(load, [builder.bitcast(slot, i8p)])
        return context.get_dummy_value()

    return sig, codegen


_FTZ_DAZ = np.int32(0x8040)  # flush-to-zero | denormals-are-zero
"""float32 kernels run with subnormals flushed to zero (x86): saturated Gaussian units otherwise
make subnormal float32 products whose microcode assists cost ~2x the whole update. float64
kernels leave the floating-point environment alone (their numbers stay the scalar kernel's)."""


@njit(cache=True, inline="always")
def _madd(a, b, c, fused):
    """a * b + c: c + a * b (two roundings, as the scalar kernel), or fused (one rounding)."""
    if fused:
        return _vfma(a, b, c)
    return c + a * b


@njit(cache=True, inline="always")
def _vexp(x, fused):
    if fused:
        return _vexp_nonpositive_fused(x)
    return _vexp_nonpositive(x)


def _make_lockstep(W: int, DT, FUSED: bool, H1: int, H2: int):
    """The lockstep kernel for W lanes of dtype DT (FUSED: multiply-adds fused); H1 = H2 = 0: sizes at run time."""
    FTZ = DT == np.float32 and _X86

    @njit(cache=True, nogil=True)
    def lockstep(PL, VL, XL, TL, n, NIN, h1_rt, h2_rt, lr, mom, use_mom, library, after_epoch, error_limit,
                 max_epochs, inv_s2, lanes, P, V, lane_offset, lane_inputs, epochs_out, error_out, converged_out):  # fmt: skip
        """Epochs over the set until every lane stopped, or one is left (returned as a bit mask)."""
        h1 = H1 if H1 > 0 else h1_rt
        h2 = H2 if H2 > 0 else h2_rt
        A1 = np.zeros(h1 * W, PL.dtype)
        Z1 = np.zeros(h1 * W, PL.dtype)
        ACC = np.zeros(h1 * W, PL.dtype)
        A2 = np.zeros(h2 * W, PL.dtype)
        Z2 = np.zeros(h2 * W, PL.dtype)
        D2 = np.zeros(h2 * W, PL.dtype)
        mxcsr = _mxcsr_swap(_FTZ_DAZ, FTZ)
        vlr = _vsplat(lr, PL, W)
        vmom = _vsplat(mom, PL, W)
        vinv = _vsplat(inv_s2, PL, W)
        vnh = _vsplat(-0.5 * inv_s2, PL, W)
        vhalf = _vsplat(0.5, PL, W)
        vzero = _vsplat(0.0, PL, W)
        vn = _vsplat(n, PL, W)
        ob1 = h1 * NIN  # W1 starts at 0
        ow2 = ob1 + h1
        ob2 = ow2 + h2 * h1
        ow3 = ob2 + h2
        ob3 = ow3 + h2
        active = (1 << lanes) - 1
        left = lanes
        epochs = 0
        kind = _UPDATE
        while True:
            total = vzero
            for p in range(n):
                xb = p * NIN * W
                for i in range(h1):
                    s = _vload(PL, (ob1 + i) * W, W, 0)
                    row = i * NIN * W
                    for c in range(NIN):
                        s = _madd(_vload(PL, row + c * W, W, 0), _vload(XL, xb + c * W, W, 2), s, FUSED)
                    _vstore(A1, i * W, s, 4)
                for i in range(h1):  # apart from the sums: independent exps overlap
                    s = _vload(A1, i * W, W, 4)
                    _vstore(Z1, i * W, _vexp(s * s * vnh, FUSED), 5)
                for j in range(h2):
                    s = _vload(PL, (ob2 + j) * W, W, 0)
                    row = (ow2 + j * h1) * W
                    for i in range(h1):
                        s = _madd(_vload(PL, row + i * W, W, 0), _vload(Z1, i * W, W, 5), s, FUSED)
                    _vstore(A2, j * W, s, 7)
                for j in range(h2):
                    s = _vload(A2, j * W, W, 7)
                    _vstore(Z2, j * W, _vexp(s * s * vnh, FUSED), 8)
                y = _vload(PL, ob3 * W, W, 0)
                for j in range(h2):
                    y = y + _vload(PL, (ow3 + j) * W, W, 0) * _vload(Z2, j * W, W, 8)
                d = _vload(TL, p * W, W, 3) - y
                total = total + vhalf * d * d
                if kind != _UPDATE:
                    continue
                g = vlr * d
                for j in range(h2):
                    k = (ow3 + j) * W
                    w = _vload(PL, k, W, 0)
                    z2 = _vload(Z2, j * W, W, 8)
                    dw = g * z2
                    if use_mom:
                        dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                        _vstore(VL, k, dw, 1)
                    wn = w + dw
                    _vstore(PL, k, wn, 0)
                    if library:
                        w = wn
                    _vstore(D2, j * W, (-_vload(A2, j * W, W, 7) * vinv * z2) * w * d, 9)
                k = ob3 * W
                dw = g
                if use_mom:
                    dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                    _vstore(VL, k, dw, 1)
                _vstore(PL, k, _vload(PL, k, W, 0) + dw, 0)
                for i in range(h1):
                    _vstore(ACC, i * W, vzero, 6)
                for j in range(h2):
                    dj = _vload(D2, j * W, W, 9)
                    gj = vlr * dj
                    row = (ow2 + j * h1) * W
                    for i in range(h1):
                        k = row + i * W
                        w = _vload(PL, k, W, 0)
                        z1 = _vload(Z1, i * W, W, 5)
                        dw = gj * z1
                        if use_mom:
                            dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                            _vstore(VL, k, dw, 1)
                        wn = (w + dw) if use_mom else _madd(gj, z1, w, FUSED)
                        _vstore(PL, k, wn, 0)
                        if library:
                            w = wn
                        _vstore(ACC, i * W, _madd(w, dj, _vload(ACC, i * W, W, 6), FUSED), 6)
                    k = (ob2 + j) * W
                    dw = gj
                    if use_mom:
                        dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                        _vstore(VL, k, dw, 1)
                    _vstore(PL, k, _vload(PL, k, W, 0) + dw, 0)
                for i in range(h1):
                    gi = vlr * ((-_vload(A1, i * W, W, 4) * vinv * _vload(Z1, i * W, W, 5)) * _vload(ACC, i * W, W, 6))
                    row = i * NIN * W
                    for c in range(NIN):
                        k = row + c * W
                        dw = gi * _vload(XL, xb + c * W, W, 2)
                        if use_mom:
                            dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                            _vstore(VL, k, dw, 1)
                        _vstore(PL, k, _vload(PL, k, W, 0) + dw, 0)
                    k = (ob1 + i) * W
                    dw = gi
                    if use_mom:
                        dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                        _vstore(VL, k, dw, 1)
                    _vstore(PL, k, _vload(PL, k, W, 0) + dw, 0)
            if kind == _UPDATE:
                epochs += 1
                if after_epoch:
                    kind = _EVALUATE
                    continue
            err = total / vn
            for lane in range(lanes):
                if active & (1 << lane):
                    e = _vlane(err, lane)
                    converged = e < error_limit
                    if converged or epochs >= max_epochs:
                        epochs_out[lane] = epochs
                        error_out[lane] = e
                        converged_out[lane] = converged
                        _lane_out(PL, VL, W, lane, P, V, lane_offset[lane], lane_inputs[lane], NIN, h1, h2)
                        active &= ~(1 << lane)
                        left -= 1
            if left == 0:
                if FTZ:
                    _mxcsr_load(mxcsr)
                return 0
            if left == 1:
                for lane in range(lanes):
                    if active & (1 << lane):
                        epochs_out[lane] = epochs
                        _lane_out(PL, VL, W, lane, P, V, lane_offset[lane], lane_inputs[lane], NIN, h1, h2)
                if FTZ:
                    _mxcsr_load(mxcsr)
                return active
            kind = _UPDATE

    return lockstep


@njit(cache=True)
def _single_in(P, V, o, Q, R, n_in, h1, h2, HP1, HP2):
    """Joint at P[o:] into the single kernel's layout (module comment): W1T | b1 | W2 | W2T | b2 | W3 | b3."""
    ow1, ob1 = o, o + h1 * n_in
    ow2 = ob1 + h1
    ob2 = ow2 + h2 * h1
    ow3 = ob2 + h2
    ob3 = ow3 + h2
    qb1 = n_in * HP1
    qw2 = qb1 + HP1
    qw2t = qw2 + h2 * HP1
    qb2 = qw2t + h1 * HP2
    qw3 = qb2 + HP2
    qb3 = qw3 + HP2
    for A, B in ((P, Q), (V, R)):
        B[:] = 0.0
        for i in range(h1):
            for c in range(n_in):
                B[c * HP1 + i] = A[ow1 + i * n_in + c]
            B[qb1 + i] = A[ob1 + i]
        for j in range(h2):
            for i in range(h1):
                B[qw2 + j * HP1 + i] = A[ow2 + j * h1 + i]
                B[qw2t + i * HP2 + j] = A[ow2 + j * h1 + i]
            B[qb2 + j] = A[ob2 + j]
            B[qw3 + j] = A[ow3 + j]
        B[qb3] = A[ob3]


@njit(cache=True)
def _single_out(P, V, o, Q, R, n_in, h1, h2, HP1, HP2):
    ow1, ob1 = o, o + h1 * n_in
    ow2 = ob1 + h1
    ob2 = ow2 + h2 * h1
    ow3 = ob2 + h2
    ob3 = ow3 + h2
    qb1 = n_in * HP1
    qw2 = qb1 + HP1
    qw2t = qw2 + h2 * HP1
    qb2 = qw2t + h1 * HP2
    qw3 = qb2 + HP2
    qb3 = qw3 + HP2
    for A, B in ((P, Q), (V, R)):
        for i in range(h1):
            for c in range(n_in):
                A[ow1 + i * n_in + c] = B[c * HP1 + i]
            A[ob1 + i] = B[qb1 + i]
        for j in range(h2):
            for i in range(h1):
                A[ow2 + j * h1 + i] = B[qw2 + j * HP1 + i]
            A[ob2 + j] = B[qb2 + j]
            A[ow3 + j] = B[qw3 + j]
        A[ob3] = B[qb3]


def _single_size(n_in: int, HP1: int, HP2: int, h1: int, h2: int, L: int) -> int:
    return n_in * HP1 + HP1 + h2 * HP1 + h1 * HP2 + HP2 + HP2 + L


def _make_single(L: int, DT, FUSED: bool, H1: int, H2: int):
    """The single-net kernel, L lanes of dtype DT per vector (FUSED as lockstep); H1 = H2 = 0: sizes at run time."""
    FTZ = DT == np.float32 and _X86
    HALF, ZERO = DT(0.5), DT(0.0)

    @njit(cache=True, nogil=True)
    def single(Q, R, X, t, h1_rt, h2_rt, lr, mom, use_mom, library, after_epoch, error_limit, max_epochs, inv_s2,
               M1, M2, S):  # fmt: skip
        """_passes on one joint in the single layout. S: scratch of 4 HP1 + 4 HP2; M1, M2: 1/0 unit masks."""
        h1 = H1 if H1 > 0 else h1_rt
        h2 = H2 if H2 > 0 else h2_rt
        HP1 = (h1 + L - 1) // L * L
        HP2 = (h2 + L - 1) // L * L
        n = X.shape[0]
        n_in = X.shape[1]
        qb1 = n_in * HP1
        qw2 = qb1 + HP1
        qw2t = qw2 + h2 * HP1
        qb2 = qw2t + h1 * HP2
        qw3 = qb2 + HP2
        qb3 = qw3 + HP2
        sz1, sacc, sa2 = HP1, 2 * HP1, 4 * HP1  # scratch: a1 | z1 | acc | - | a2 | z2 | d2 | lr d2
        sz2 = sa2 + HP2
        sd2 = sz2 + HP2
        sg2 = sd2 + HP2
        mxcsr = _mxcsr_swap(_FTZ_DAZ, FTZ)
        vnh = _vsplat(-0.5 * inv_s2, Q, L)
        vinv = _vsplat(inv_s2, Q, L)
        vlr = _vsplat(lr, Q, L)
        vmom = _vsplat(mom, Q, L)
        vzero = _vsplat(0.0, Q, L)
        epochs = 0
        err = ZERO
        converged = n == 0
        kind = _UPDATE if (n > 0 and max_epochs > 0) else _DONE
        while kind != _DONE:
            total = ZERO
            for p in range(n):
                for u in range(0, HP1, L):
                    s = _vload(Q, qb1 + u, L, 0)
                    for c in range(n_in):
                        s = _madd(_vload(Q, c * HP1 + u, L, 0), _vsplat(X[p, c], Q, L), s, FUSED)
                    _vstore(S, u, s, 4)
                for u in range(0, HP1, L):
                    s = _vload(S, u, L, 4)
                    _vstore(S, sz1 + u, _vexp(s * s * vnh, FUSED) * _vload(M1, u, L, 2), 4)
                for v in range(0, HP2, L):
                    s = _vload(Q, qb2 + v, L, 0)
                    for i in range(h1):
                        s = _madd(_vload(Q, qw2t + i * HP2 + v, L, 0), _vsplat(S[sz1 + i], Q, L), s, FUSED)
                    _vstore(S, sa2 + v, s, 4)
                for v in range(0, HP2, L):
                    s = _vload(S, sa2 + v, L, 4)
                    _vstore(S, sz2 + v, _vexp(s * s * vnh, FUSED) * _vload(M2, v, L, 2), 4)
                y = Q[qb3]
                for j in range(h2):
                    y += Q[qw3 + j] * S[sz2 + j]
                d_out = t[p] - y
                total += HALF * d_out * d_out
                if kind != _UPDATE:
                    continue
                g = lr * d_out
                vg = _vsplat(g, Q, L)
                vd = _vsplat(d_out, Q, L)
                for v in range(0, HP2, L):
                    k = qw3 + v
                    w = _vload(Q, k, L, 0)
                    z2 = _vload(S, sz2 + v, L, 4)
                    dw = vg * z2
                    if use_mom:
                        dw = _madd(vmom, _vload(R, k, L, 1), dw, FUSED)
                        _vstore(R, k, dw, 1)
                    wn = w + dw
                    _vstore(Q, k, wn, 0)
                    if library:
                        w = wn
                    d2 = (-_vload(S, sa2 + v, L, 4) * vinv * z2) * w * vd
                    _vstore(S, sd2 + v, d2, 4)
                    _vstore(S, sg2 + v, vlr * d2, 4)
                dwv = vg  # b3, in lane 0 of its vector slot (the other lanes are unused)
                if use_mom:
                    dwv = _madd(vmom, _vload(R, qb3, L, 1), dwv, FUSED)
                    _vstore(R, qb3, dwv, 1)
                _vstore(Q, qb3, _vload(Q, qb3, L, 0) + dwv, 0)
                for u in range(0, HP1, L):
                    _vstore(S, sacc + u, vzero, 4)
                for j in range(h2):  # W2 row by row (j in order), with the delta_1 sums
                    dj = _vsplat(S[sd2 + j], Q, L)
                    gj = _vsplat(S[sg2 + j], Q, L)
                    for u in range(0, HP1, L):
                        k = qw2 + j * HP1 + u
                        w = _vload(Q, k, L, 0)
                        z1 = _vload(S, sz1 + u, L, 4)
                        dw = gj * z1
                        if use_mom:
                            dw = _madd(vmom, _vload(R, k, L, 1), dw, FUSED)
                            _vstore(R, k, dw, 1)
                        wn = (w + dw) if use_mom else _madd(gj, z1, w, FUSED)
                        _vstore(Q, k, wn, 0)
                        if library:
                            w = wn
                        _vstore(S, sacc + u, _madd(w, dj, _vload(S, sacc + u, L, 4), FUSED), 4)
                for i in range(h1):  # the transposed copy gets the same dw
                    zi = _vsplat(S[sz1 + i], Q, L)
                    for v in range(0, HP2, L):
                        k = qw2t + i * HP2 + v
                        g2 = _vload(S, sg2 + v, L, 4)
                        dw = g2 * zi
                        if use_mom:
                            dw = _madd(vmom, _vload(R, k, L, 1), dw, FUSED)
                            _vstore(R, k, dw, 1)
                        w = _vload(Q, k, L, 0)
                        _vstore(Q, k, (w + dw) if use_mom else _madd(g2, zi, w, FUSED), 0)
                for v in range(0, HP2, L):
                    k = qb2 + v
                    dw = _vload(S, sg2 + v, L, 4)
                    if use_mom:
                        dw = _madd(vmom, _vload(R, k, L, 1), dw, FUSED)
                        _vstore(R, k, dw, 1)
                    _vstore(Q, k, _vload(Q, k, L, 0) + dw, 0)
                for u in range(0, HP1, L):
                    gi = vlr * ((-_vload(S, u, L, 4) * vinv * _vload(S, sz1 + u, L, 4)) * _vload(S, sacc + u, L, 4))
                    for c in range(n_in):
                        k = c * HP1 + u
                        dw = gi * _vsplat(X[p, c], Q, L)
                        if use_mom:
                            dw = _madd(vmom, _vload(R, k, L, 1), dw, FUSED)
                            _vstore(R, k, dw, 1)
                        _vstore(Q, k, _vload(Q, k, L, 0) + dw, 0)
                    k = qb1 + u
                    dw = gi
                    if use_mom:
                        dw = _madd(vmom, _vload(R, k, L, 1), dw, FUSED)
                        _vstore(R, k, dw, 1)
                    _vstore(Q, k, _vload(Q, k, L, 0) + dw, 0)
            if kind == _UPDATE:
                epochs += 1
                if after_epoch:
                    kind = _EVALUATE
                    continue
            err = total / DT(n)
            converged = err < error_limit
            if converged or epochs >= max_epochs:
                kind = _DONE
            else:
                kind = _UPDATE
        if FTZ:
            _mxcsr_load(mxcsr)
        return epochs, err, converged

    return single


_KERNELS: dict = {}


def _kernel(kind: str, dtype, fused: bool, hidden: tuple[int, int]):
    lanes = _F64_LANES if dtype == np.float64 else _F32_LANES
    key = (kind, np.dtype(dtype).name, bool(fused), hidden if tuple(hidden) in _SPECIALIZED else (0, 0))
    fn = _KERNELS.get(key)
    if fn is None:
        make = {"lockstep": _make_lockstep, "single": _make_single, "engine": _make_engine}[kind]
        fn = _KERNELS[key] = make(lanes, np.dtype(dtype).type, bool(fused), *key[3])
    return fn


def _aligned(size: int, dtype, align: int = 64) -> np.ndarray:
    """Zeros starting on a cache line (vector loads then never split a line)."""
    itemsize = np.dtype(dtype).itemsize
    buf = np.zeros(size + align // itemsize, dtype)
    start = (-buf.ctypes.data % align) // itemsize
    return buf[start : start + size]


PRECISIONS = ("float64", "float32", "float64-fma", "float32-fma")
"""Arithmetic of the faithful trainer (``NetworkSpec.precision``, default "float64"):
"float64" is the reference rule (the default, the same numbers as ``train_reference`` to ~1e-15
per step); the others are named, non-default options that change the rounding: float32
storage and arithmetic, and/or fused multiply-adds. docs/benchmarks.md measures their drift."""


def _precision(spec: NetworkSpec) -> tuple[type, bool]:
    """(dtype, fused) of the spec's precision."""
    precision = spec.precision
    if precision not in PRECISIONS:  # a spec built with model_copy skips validation
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return (np.float32 if precision.startswith("float32") else np.float64), precision.endswith("-fma")


def _train_single_joint(state, k, X, t, dtype, fused, args, report) -> None:
    """Joint k alone (from its current weights) with the single kernel; continues report.epochs[k]."""
    lr, mom, library, after_epoch, error_limit, max_epochs, inv_s2 = args
    h1, h2 = state.hidden
    L = _F64_LANES if dtype == np.float64 else _F32_LANES
    HP1, HP2 = -(-h1 // L) * L, -(-h2 // L) * L
    n_in = X.shape[1]
    size = _single_size(n_in, HP1, HP2, h1, h2, L)
    Q, R = _aligned(size, dtype), _aligned(size, dtype)
    S = _aligned(4 * HP1 + 4 * HP2, dtype)
    M1, M2 = _aligned(HP1, dtype), _aligned(HP2, dtype)
    M1[:h1] = 1.0
    M2[:h2] = 1.0
    o = int(state.offsets[k])
    _single_in(state.params, state.velocity, o, Q, R, n_in, h1, h2, HP1, HP2)
    epochs, err, converged = _kernel("single", dtype, fused, (h1, h2))(
        Q, R, np.ascontiguousarray(X, dtype), np.ascontiguousarray(t, dtype), h1, h2, dtype(lr), dtype(mom),
        mom != 0.0, library, after_epoch, error_limit, max_epochs - int(report.epochs[k]), dtype(inv_s2), M1, M2, S,
    )  # fmt: skip
    _single_out(state.params, state.velocity, o, Q, R, n_in, h1, h2, HP1, HP2)
    report.epochs[k] += epochs
    report.error[k] = err
    report.converged[k] = converged


def _train_simd(state: NetworkState, inputs, U, targets, spec: NetworkSpec, chain: bool, dtype, fused: bool) -> TrainReport:
    """The faithful rule on the SIMD kernels: joints in lockstep while two or more train, then one by one."""
    n, joints = inputs.shape[0], state.joints
    report = _new_report(joints)
    if n == 0:
        report.converged[:] = True
        return report
    h1, h2 = state.hidden
    args = (
        float(spec.learning_rate), float(spec.momentum), spec.update_order == "library",
        spec.error_measure == "after-epoch", float(spec.error_limit), int(spec.max_iterations),
        1.0 / (float(state.sigma) * float(state.sigma)),
    )  # fmt: skip
    lr, mom, library, after_epoch, error_limit, max_epochs, inv_s2 = args

    def x_of(k):
        return np.hstack([inputs, U[:, : int(state.in_features[k]) - 2]])

    if chain:  # joint k needs the trained outputs of joints < k: one at a time
        for k in range(joints):
            _train_single_joint(state, k, x_of(k), targets[:, k], dtype, fused, args, report)
            if k + 1 < joints:
                U[:, k] = predict(state, inputs, U)[:, k]  # float64 forward pass of the trained weights
        return report
    W = _F64_LANES if dtype == np.float64 else _F32_LANES
    alone = list(range(joints)) if joints == 1 else []
    for first in range(0, joints, W) if joints > 1 else ():
        group = list(range(first, min(joints, first + W)))
        if len(group) == 1:
            alone += group
            continue
        n_ins = state.in_features[group].astype(np.int64)
        NIN = int(n_ins.max())
        PL = _aligned(joint_size(NIN, h1, h2) * W, dtype)
        VL = _aligned(PL.size, dtype)
        XL = _aligned(n * NIN * W, dtype)
        TL = _aligned(n * W, dtype)
        XL3, TL2 = XL.reshape(n, NIN, W), TL.reshape(n, W)
        for lane, k in enumerate(group):
            _lane_in(PL, VL, W, lane, state.params, state.velocity, int(state.offsets[k]), int(n_ins[lane]), NIN, h1, h2)
            XL3[:, : n_ins[lane], lane] = x_of(k)
            TL2[:, lane] = targets[:, k]
        epochs, error = np.zeros(W, np.int64), np.zeros(W)
        converged = np.zeros(W, np.bool_)
        left = _kernel("lockstep", dtype, fused, (h1, h2))(
            PL, VL, XL, TL, n, NIN, h1, h2, dtype(lr), dtype(mom), mom != 0.0, library, after_epoch, error_limit,
            max_epochs, dtype(inv_s2), len(group), state.params, state.velocity, state.offsets[group].astype(np.int64),
            n_ins, epochs, error, converged,
        )  # fmt: skip
        for lane, k in enumerate(group):
            report.epochs[k], report.error[k], report.converged[k] = epochs[lane], error[lane], converged[lane]
            if left & (1 << lane):
                alone.append(k)
    for k in alone:
        _train_single_joint(state, k, x_of(k), targets[:, k], dtype, fused, args, report)
    return report


# ------------------------------------------- many trainings in lockstep (option)
#
# TrainingEngine trains the nets of many independent train() calls (other runs,
# other cells with the same architecture) in the lanes of one kernel: a lane
# holds one joint of one call (a "job"), with its own set, pattern counter,
# epoch counter and stop; when a job stops its lane takes the next queued job.
# So the lanes stay full whatever the joints of one call do. Each job's
# arithmetic is the lockstep kernel's lane arithmetic, so (float64) every
# call's result is the one train() gives, bit for bit. Supported: the
# "during-epoch" error and HAEA upstream inputs (no chaining); other calls are
# trained by train() when they are submitted.


def _make_engine(W: int, DT, FUSED: bool, H1: int, H2: int):
    """The job-lanes kernel for W lanes of dtype DT; H1 = H2 = 0: hidden sizes at run time."""
    FTZ = DT == np.float32 and _X86

    @njit(cache=True, nogil=True)
    def engine(PL, VL, JP, JV, XJ, TJ, job_row, job_n, queue, head, NIN, h1_rt, h2_rt, lr, mom, use_mom, library,
               error_limit, max_epochs, inv_s2, lane_job, lane_p, lane_epochs, TOT, XL, TL,
               job_epochs, job_error, job_converged, finished):  # fmt: skip
        """Run until at least one job stops (then refill lanes and return) or no lane has a job.

        Returns (new head of the queue, number of jobs stopped, written to finished[:count]).
        """
        h1 = H1 if H1 > 0 else h1_rt
        h2 = H2 if H2 > 0 else h2_rt
        S = h1 * NIN + h1 + h2 * h1 + h2 + h2 + 1
        A1 = np.zeros(h1 * W, PL.dtype)
        Z1 = np.zeros(h1 * W, PL.dtype)
        ACC = np.zeros(h1 * W, PL.dtype)
        A2 = np.zeros(h2 * W, PL.dtype)
        Z2 = np.zeros(h2 * W, PL.dtype)
        D2 = np.zeros(h2 * W, PL.dtype)
        vlr = _vsplat(lr, PL, W)
        vmom = _vsplat(mom, PL, W)
        vinv = _vsplat(inv_s2, PL, W)
        vnh = _vsplat(-0.5 * inv_s2, PL, W)
        vhalf = _vsplat(0.5, PL, W)
        vzero = _vsplat(0.0, PL, W)
        ob1 = h1 * NIN
        ow2 = ob1 + h1
        ob2 = ow2 + h2 * h1
        ow3 = ob2 + h2
        ob3 = ow3 + h2
        count = 0
        mxcsr = _mxcsr_swap(_FTZ_DAZ, FTZ)
        while True:
            active = 0
            for lane in range(W):  # fill free lanes from the queue
                if lane_job[lane] < 0 and head < queue.shape[0]:
                    job = queue[head]
                    head += 1
                    for q in range(S):
                        PL[q * W + lane] = JP[job * S + q]
                        VL[q * W + lane] = JV[job * S + q]
                    lane_job[lane] = job
                    lane_p[lane] = 0
                    lane_epochs[lane] = 0
                    TOT[lane] = 0.0
                if lane_job[lane] >= 0:
                    active += 1
            if active == 0 or count > 0:
                if FTZ:
                    _mxcsr_load(mxcsr)
                return head, count
            # run until a job stops
            while count == 0:
                for lane in range(W):  # this step's pattern of every lane
                    job = lane_job[lane]
                    if job >= 0:
                        row = job_row[job] + lane_p[lane]
                        for c in range(NIN):
                            XL[c * W + lane] = XJ[row * NIN + c]
                        TL[lane] = TJ[row]
                    else:
                        for c in range(NIN):
                            XL[c * W + lane] = 0.0
                        TL[lane] = 0.0
                for i in range(h1):
                    s = _vload(PL, (ob1 + i) * W, W, 0)
                    row = i * NIN * W
                    for c in range(NIN):
                        s = _madd(_vload(PL, row + c * W, W, 0), _vload(XL, c * W, W, 2), s, FUSED)
                    _vstore(A1, i * W, s, 4)
                for i in range(h1):
                    s = _vload(A1, i * W, W, 4)
                    _vstore(Z1, i * W, _vexp(s * s * vnh, FUSED), 5)
                for j in range(h2):
                    s = _vload(PL, (ob2 + j) * W, W, 0)
                    row = (ow2 + j * h1) * W
                    for i in range(h1):
                        s = _madd(_vload(PL, row + i * W, W, 0), _vload(Z1, i * W, W, 5), s, FUSED)
                    _vstore(A2, j * W, s, 7)
                for j in range(h2):
                    s = _vload(A2, j * W, W, 7)
                    _vstore(Z2, j * W, _vexp(s * s * vnh, FUSED), 8)
                y = _vload(PL, ob3 * W, W, 0)
                for j in range(h2):  # not fused, like the other kernels
                    y = y + _vload(PL, (ow3 + j) * W, W, 0) * _vload(Z2, j * W, W, 8)
                d = _vload(TL, 0, W, 3) - y
                _vstore(TOT, 0, _vload(TOT, 0, W, 10) + vhalf * d * d, 10)
                g = vlr * d
                for j in range(h2):
                    k = (ow3 + j) * W
                    w = _vload(PL, k, W, 0)
                    z2 = _vload(Z2, j * W, W, 8)
                    dw = g * z2
                    if use_mom:
                        dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                        _vstore(VL, k, dw, 1)
                    wn = w + dw
                    _vstore(PL, k, wn, 0)
                    if library:
                        w = wn
                    _vstore(D2, j * W, (-_vload(A2, j * W, W, 7) * vinv * z2) * w * d, 9)
                k = ob3 * W
                dw = g
                if use_mom:
                    dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                    _vstore(VL, k, dw, 1)
                _vstore(PL, k, _vload(PL, k, W, 0) + dw, 0)
                for i in range(h1):
                    _vstore(ACC, i * W, vzero, 6)
                for j in range(h2):
                    dj = _vload(D2, j * W, W, 9)
                    gj = vlr * dj
                    row = (ow2 + j * h1) * W
                    for i in range(h1):
                        k = row + i * W
                        w = _vload(PL, k, W, 0)
                        z1 = _vload(Z1, i * W, W, 5)
                        dw = gj * z1
                        if use_mom:
                            dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                            _vstore(VL, k, dw, 1)
                        wn = (w + dw) if use_mom else _madd(gj, z1, w, FUSED)
                        _vstore(PL, k, wn, 0)
                        if library:
                            w = wn
                        _vstore(ACC, i * W, _madd(w, dj, _vload(ACC, i * W, W, 6), FUSED), 6)
                    k = (ob2 + j) * W
                    dw = gj
                    if use_mom:
                        dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                        _vstore(VL, k, dw, 1)
                    _vstore(PL, k, _vload(PL, k, W, 0) + dw, 0)
                for i in range(h1):
                    gi = vlr * ((-_vload(A1, i * W, W, 4) * vinv * _vload(Z1, i * W, W, 5)) * _vload(ACC, i * W, W, 6))
                    row = i * NIN * W
                    for c in range(NIN):
                        k = row + c * W
                        dw = gi * _vload(XL, c * W, W, 2)
                        if use_mom:
                            dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                            _vstore(VL, k, dw, 1)
                        _vstore(PL, k, _vload(PL, k, W, 0) + dw, 0)
                    k = (ob1 + i) * W
                    dw = gi
                    if use_mom:
                        dw = _madd(vmom, _vload(VL, k, W, 1), dw, FUSED)
                        _vstore(VL, k, dw, 1)
                    _vstore(PL, k, _vload(PL, k, W, 0) + dw, 0)
                for lane in range(W):  # epoch ends and stops, lane by lane
                    job = lane_job[lane]
                    if job < 0:
                        continue
                    lane_p[lane] += 1
                    if lane_p[lane] < job_n[job]:
                        continue
                    lane_epochs[lane] += 1
                    e = TOT[lane] / DT(job_n[job])
                    converged = e < error_limit
                    if converged or lane_epochs[lane] >= max_epochs:
                        for q in range(S):
                            JP[job * S + q] = PL[q * W + lane]
                            JV[job * S + q] = VL[q * W + lane]
                        job_epochs[job] = lane_epochs[lane]
                        job_error[job] = e
                        job_converged[job] = converged
                        finished[count] = job
                        count += 1
                        lane_job[lane] = -1
                    else:
                        lane_p[lane] = 0
                        TOT[lane] = 0.0

    return engine


class TrainingEngine:
    """Trains the networks of many independent ``train`` calls together, lanes refilled as jobs stop.

    For one architecture (``spec``'s hidden sizes and structure, ``joints``) and one
    training rule (``spec``; its ``precision`` too). Use ``train_many`` for a batch, or
    ``submit`` + ``advance`` to keep feeding calls as earlier ones finish (e.g. the
    next call of each of several runs). Results equal ``train``'s (float64: bit for bit).
    """

    def __init__(self, spec: NetworkSpec, joints: int):
        self.spec = spec
        self.joints = int(joints)
        self.dtype, self.fused = _precision(spec)
        self.W = _F64_LANES if self.dtype == np.float64 else _F32_LANES
        self.hidden = tuple(int(h) for h in spec.hidden)
        self.in_features = joint_inputs(self.joints, spec.structure)
        self.NIN = int(self.in_features.max())
        self.S = joint_size(self.NIN, *self.hidden)
        self.supported = spec.error_measure == "during-epoch" and not (
            spec.structure == "dependent" and spec.dependent_inputs == "network"
        )
        W, S = self.W, self.S
        self.PL, self.VL = _aligned(S * W, self.dtype), _aligned(S * W, self.dtype)
        self.XL, self.TL, self.TOT = _aligned(self.NIN * W, self.dtype), _aligned(W, self.dtype), _aligned(W, self.dtype)
        self.lane_job = np.full(W, -1, np.int64)
        self.lane_p = np.zeros(W, np.int64)
        self.lane_epochs = np.zeros(W, np.int64)
        self._reset_jobs()
        self._calls: dict[int, dict] = {}
        self._next_ticket = 0
        self._done: list[tuple[int, TrainReport]] = []

    def _reset_jobs(self) -> None:
        self.JP = np.zeros(0, self.dtype)
        self.JV = np.zeros(0, self.dtype)
        self.XJ = np.zeros(0, self.dtype)
        self.TJ = np.zeros(0, self.dtype)
        self.job_row = np.zeros(0, np.int64)
        self.job_n = np.zeros(0, np.int64)
        self.job_epochs = np.zeros(0, np.int64)
        self.job_error = np.zeros(0)
        self.job_converged = np.zeros(0, np.bool_)
        self.job_call: list[tuple[int, int]] = []  # (ticket, joint)
        self.queue = np.zeros(0, np.int64)
        self.head = 0

    def _compact(self) -> None:
        """Drop the tables' rows of stopped jobs (keeps queued jobs and those in lanes), renumbering jobs."""
        in_lanes = [int(j) for j in self.lane_job if j >= 0]
        live = np.array(sorted(in_lanes + [int(j) for j in self.queue[self.head :]]), dtype=np.int64)
        new_id = np.full(self.job_n.size, -1, np.int64)
        new_id[live] = np.arange(live.size)
        S, NIN = self.S, self.NIN
        self.JP = self.JP.reshape(-1, S)[live].reshape(-1)
        self.JV = self.JV.reshape(-1, S)[live].reshape(-1)
        rows = np.concatenate([np.arange(r, r + n) for r, n in zip(self.job_row[live], self.job_n[live])] or [np.zeros(0, np.int64)])
        self.XJ = self.XJ.reshape(-1, NIN)[rows].reshape(-1)
        self.TJ = self.TJ[rows]
        self.job_n = self.job_n[live]
        self.job_row = np.concatenate([[0], np.cumsum(self.job_n)[:-1]]).astype(np.int64) if live.size else self.job_n.copy()
        self.job_epochs = self.job_epochs[live]
        self.job_error = self.job_error[live]
        self.job_converged = self.job_converged[live]
        self.job_call = [self.job_call[j] for j in live]
        self.queue = new_id[self.queue[self.head :]]
        self.head = 0
        for lane in range(self.W):
            if self.lane_job[lane] >= 0:
                self.lane_job[lane] = new_id[self.lane_job[lane]]

    @property
    def busy(self) -> bool:
        return bool(self._calls)

    def submit(self, state: NetworkState, inputs, upstream, targets) -> int:
        """Queue one train() call (its state is updated in place when it completes); returns its ticket."""
        spec = self.spec
        state.check(spec)
        if state.joints != self.joints:
            raise ValueError(f"engine is for {self.joints} joints, state has {state.joints}")
        inputs = np.ascontiguousarray(inputs, dtype=np.float64)
        n = inputs.shape[0]
        inputs = _as_matrix(inputs, n, 2, "inputs")
        targets = _as_matrix(targets, n, self.joints, "targets")
        ticket = self._next_ticket
        self._next_ticket += 1
        if not self.supported or n == 0:
            self._done.append((ticket, train(state, inputs, upstream, targets, spec)))
            return ticket
        U = _upstream_work(state, n, upstream, False)
        if not self._calls:  # nothing in flight: start the job tables afresh
            self._reset_jobs()
        elif self.job_n.size > 64 + 2 * (self.queue.size - self.head + self.W):
            self._compact()
        first = self.job_n.size
        h1, h2 = self.hidden
        NIN, S = self.NIN, self.S
        jp, jv = np.zeros((self.joints, S), self.dtype), np.zeros((self.joints, S), self.dtype)
        xj = np.zeros((self.joints, n, NIN), self.dtype)
        for k in range(self.joints):
            n_in = int(self.in_features[k])
            _lane_in(jp[k], jv[k], 1, 0, state.params, state.velocity, int(state.offsets[k]), n_in, NIN, h1, h2)
            xj[k, :, :n_in] = np.hstack([inputs, U[:, : n_in - 2]])
        rows = self.XJ.size // NIN
        self.JP = np.concatenate([self.JP, jp.reshape(-1)])
        self.JV = np.concatenate([self.JV, jv.reshape(-1)])
        self.XJ = np.concatenate([self.XJ, xj.reshape(-1)])
        self.TJ = np.concatenate([self.TJ, np.ascontiguousarray(targets.T, dtype=self.dtype).reshape(-1)])
        self.job_row = np.concatenate([self.job_row, rows + n * np.arange(self.joints, dtype=np.int64)])
        self.job_n = np.concatenate([self.job_n, np.full(self.joints, n, np.int64)])
        self.job_epochs = np.concatenate([self.job_epochs, np.zeros(self.joints, np.int64)])
        self.job_error = np.concatenate([self.job_error, np.zeros(self.joints)])
        self.job_converged = np.concatenate([self.job_converged, np.zeros(self.joints, np.bool_)])
        self.job_call += [(ticket, k) for k in range(self.joints)]
        self.queue = np.concatenate([self.queue, first + np.arange(self.joints, dtype=np.int64)])
        self._calls[ticket] = {"state": state, "left": self.joints, "report": _new_report(self.joints)}
        return ticket

    def advance(self) -> list[tuple[int, TrainReport]]:
        """Train until at least one submitted call completes; its (ticket, report) pairs, states updated."""
        done, self._done = self._done, []
        if done or not self._calls:
            return done
        spec, (h1, h2), dt = self.spec, self.hidden, self.dtype
        kernel = _kernel("engine", dt, self.fused, self.hidden)
        finished = np.zeros(self.W, np.int64)
        while not done:
            self.head, count = kernel(
                self.PL, self.VL, self.JP, self.JV, self.XJ, self.TJ, self.job_row, self.job_n, self.queue,
                self.head, self.NIN, h1, h2, dt(spec.learning_rate), dt(spec.momentum), spec.momentum != 0.0,
                spec.update_order == "library", float(spec.error_limit), int(spec.max_iterations),
                dt(1.0 / (float(spec.sigma) * float(spec.sigma))), self.lane_job, self.lane_p, self.lane_epochs,
                self.TOT, self.XL, self.TL, self.job_epochs, self.job_error, self.job_converged, finished,
            )  # fmt: skip
            for job in finished[:count]:
                ticket, k = self.job_call[job]
                call = self._calls[ticket]
                state, report = call["state"], call["report"]
                S = self.S
                _lane_out(self.JP[job * S : (job + 1) * S], self.JV[job * S : (job + 1) * S], 1, 0, state.params,
                          state.velocity, int(state.offsets[k]), int(self.in_features[k]), self.NIN, h1, h2)  # fmt: skip
                report.epochs[k] = self.job_epochs[job]
                report.error[k] = self.job_error[job]
                report.converged[k] = self.job_converged[job]
                call["left"] -= 1
                if call["left"] == 0:
                    del self._calls[ticket]
                    done.append((ticket, report))
            if count == 0 and not done:  # pragma: no cover - an invariant (jobs queued but none ran)
                raise RuntimeError("TrainingEngine: no job progressed")
        return done

    def train_many(self, items) -> list[TrainReport]:
        """[(state, inputs, upstream, targets), ...] -> their reports, as train() on each (states updated)."""
        tickets = [self.submit(*item) for item in items]
        reports: dict[int, TrainReport] = {}
        while len(reports) < len(tickets):
            reports.update(self.advance())
        return [reports[t] for t in tickets]


# ---------------------------------------------------------------- public API


def _as_matrix(a, n: int, cols: int, name: str) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.shape != (n, cols):
        raise ValueError(f"{name} must have shape ({n}, {cols}), got {a.shape}")
    return a


def _upstream_work(state: NetworkState, n: int, upstream, chain: bool) -> np.ndarray:
    """A private copy of the upstream commands (the kernel writes it when chaining)."""
    if state.structure != "dependent" or chain or upstream is None:
        if state.structure == "dependent" and not chain and upstream is None:
            raise ValueError("the dependent structure trains on upstream commands: pass upstream")
        return np.zeros((n, state.joints))
    return _as_matrix(upstream, n, state.joints, "upstream").copy()


_NO_OUTPUTS = np.zeros((0, 0))

FAITHFUL_KERNELS = ("simd", "scalar")
faithful_kernel = "simd"
"""Which compiled kernel runs the faithful float64 rule: "simd" (joints in lockstep, then the
single-net SIMD kernel) or "scalar" (``_train_kernel``, always used for chaining and predict).
Both give the same numbers bit for bit; the switch exists for benchmarks and tests."""


def _new_report(joints: int) -> TrainReport:
    return TrainReport(np.zeros(joints, np.int64), np.zeros(joints), np.zeros(joints, np.bool_))


def train(state: NetworkState, inputs, upstream, targets, spec: NetworkSpec) -> TrainReport:
    """Train every joint's network on the set, from its current weights (MODEL.md section 3).

    ``inputs[p] = (r/V_m, phi/180)``; ``targets[p, k]`` joint k's normalized
    command; ``upstream[p, k]`` the command fed to the nets of joints > k in the
    dependent structure (ignored, may be None, when independent or when
    ``spec.dependent_inputs == "network"``: then joint k is fed the chained
    outputs of the already trained nets 0..k-1). ``spec.trainer`` selects the
    faithful compiled trainer or the torch full-batch option. Updates
    ``state`` in place.
    """
    state.check(spec)
    inputs = np.ascontiguousarray(inputs, dtype=np.float64)
    n = inputs.shape[0]
    inputs = _as_matrix(inputs, n, 2, "inputs")
    targets = _as_matrix(targets, n, state.joints, "targets")
    chain = state.structure == "dependent" and spec.dependent_inputs == "network"
    U = _upstream_work(state, n, upstream, chain)
    if spec.trainer == "torch-batch":
        return _train_torch_batch(state, inputs, U, targets, spec, chain)
    dtype, fused = _precision(spec)
    if dtype != np.float64 or fused or (faithful_kernel == "simd" and not chain):
        return _train_simd(state, inputs, U, targets, spec, chain, dtype, fused)
    report = _new_report(state.joints)
    _train_kernel(
        state.params, state.velocity, state.offsets, state.in_features, state.hidden[0], state.hidden[1],
        inputs, U, targets, float(spec.learning_rate), float(spec.momentum), spec.update_order == "library",
        spec.error_measure == "after-epoch", float(spec.error_limit), int(spec.max_iterations),
        float(state.sigma), chain, _NO_OUTPUTS, report.epochs, report.error, report.converged,
    )  # fmt: skip
    return report


def predict(state: NetworkState, inputs, upstream=None) -> np.ndarray:
    """Normalized commands [n, joints]; dependent: chained unless ``upstream`` commands are given."""
    inputs = np.ascontiguousarray(inputs, dtype=np.float64)
    n = inputs.shape[0]
    inputs = _as_matrix(inputs, n, 2, "inputs")
    chain = state.structure == "dependent" and upstream is None
    U = np.zeros((n, state.joints)) if upstream is None else _as_matrix(upstream, n, state.joints, "upstream")
    outputs = np.zeros((n, state.joints))
    report = _new_report(state.joints)
    _train_kernel(
        state.params, state.velocity, state.offsets, state.in_features, state.hidden[0], state.hidden[1],
        inputs, U, outputs, 0.0, 0.0, False, False, 0.0, 0, float(state.sigma), chain, outputs,
        report.epochs, report.error, report.converged,
    )  # fmt: skip
    return outputs


# ------------------------------------------------------ numpy reference (slow)


def _gauss(a: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-(a * a) / (2.0 * sigma * sigma))


def _forward_reference(layers, x: np.ndarray, sigma: float):
    W1, b1, W2, b2, W3, b3 = layers
    a1 = W1 @ x + b1
    z1 = _gauss(a1, sigma)
    a2 = W2 @ z1 + b2
    z2 = _gauss(a2, sigma)
    y = float(W3[0] @ z2 + b3[0])
    return a1, z1, a2, z2, y


def reference_step(layers, velocity, x, target, sigma, lr, momentum=0.0, library=False) -> float:
    """One online update (in place) of one net on one pattern; returns 0.5 * err^2 before it.

    ``layers``/``velocity``: (W1, b1, W2, b2, W3, b3) arrays as NetworkState.layers gives.
    """
    W1, b1, W2, b2, W3, b3 = layers
    a1, z1, a2, z2, y = _forward_reference(layers, x, sigma)
    d_out = target - y

    def apply(w, v, dw):
        if momentum != 0.0:
            dw = dw + momentum * v
            v[...] = dw
        w += dw

    W3_old, W2_old = W3.copy(), W2.copy()
    apply(W3, velocity[4], lr * d_out * z2[None, :])
    apply(b3, velocity[5], np.array([lr * d_out]))
    d2 = (-a2 / sigma**2 * z2) * (W3 if library else W3_old)[0] * d_out
    apply(W2, velocity[2], lr * np.outer(d2, z1))
    apply(b2, velocity[3], lr * d2)
    d1 = (-a1 / sigma**2 * z1) * ((W2 if library else W2_old).T @ d2)
    apply(W1, velocity[0], lr * np.outer(d1, x))
    apply(b1, velocity[1], lr * d1)
    return 0.5 * d_out * d_out


def _joint_x(inputs: np.ndarray, U: np.ndarray, n_in: int) -> np.ndarray:
    return np.hstack([inputs, U[:, : n_in - 2]])


def predict_reference(state: NetworkState, inputs, upstream=None) -> np.ndarray:
    """Plain numpy forward pass of every joint (same semantics as ``predict``)."""
    inputs = np.asarray(inputs, dtype=np.float64)
    n = inputs.shape[0]
    out = np.zeros((n, state.joints))
    U = out if (upstream is None) else np.asarray(upstream, dtype=np.float64)
    for k in range(state.joints):
        X = _joint_x(inputs, U, int(state.in_features[k]))
        layers = state.layers(k)
        out[:, k] = [_forward_reference(layers, X[p], state.sigma)[4] for p in range(n)]
    return out


def train_reference(state: NetworkState, inputs, upstream, targets, spec: NetworkSpec) -> TrainReport:
    """The faithful rule as a plain numpy per-pattern loop: same results as ``train``, ~100x slower."""
    state.check(spec)
    inputs = np.asarray(inputs, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.float64)
    n = inputs.shape[0]
    chain = state.structure == "dependent" and spec.dependent_inputs == "network"
    U = _upstream_work(state, n, upstream, chain)
    report = _new_report(state.joints)
    library = spec.update_order == "library"
    for k in range(state.joints):
        X = _joint_x(inputs, U, int(state.in_features[k]))
        layers, velocity = state.layers(k), state.layers(k, "velocity")
        epochs, err, converged = 0, 0.0, n == 0
        while not converged and epochs < spec.max_iterations:
            errors = [
                reference_step(layers, velocity, X[p], targets[p, k], state.sigma, spec.learning_rate,
                               spec.momentum, library)
                for p in range(n)
            ]  # fmt: skip
            if spec.error_measure == "after-epoch":
                outputs = [_forward_reference(layers, X[p], state.sigma)[4] for p in range(n)]
                errors = [0.5 * (targets[p, k] - y) ** 2 for p, y in enumerate(outputs)]
            epochs += 1
            err = float(np.mean(errors))
            converged = err < spec.error_limit
        report.epochs[k], report.error[k], report.converged[k] = epochs, err, converged
        if chain:
            U[:, k] = [_forward_reference(layers, X[p], state.sigma)[4] for p in range(n)]
    return report


# ------------------------------------------------- torch full-batch (option)


def _train_torch_batch(state, inputs, U, targets, spec, chain) -> TrainReport:
    """NOT the faithful trainer: full-batch Adam (lr = spec.learning_rate) on each joint's mean error.

    Same stop rules (one iteration = one full-batch step; error before the
    step, or after it with "after-epoch"). Adam's moments start fresh every
    call; the momentum buffers of the state are not used.
    """
    import torch

    from motionlearn.networks import ArmNetworks, to_arrays

    nets = ArmNetworks.from_state(state)
    joints = state.joints
    report = _new_report(joints)
    x_base = torch.from_numpy(inputs)
    for k, net in enumerate(nets.nets):
        x = torch.cat([x_base, torch.from_numpy(U[:, :k])], dim=1) if state.structure == "dependent" else x_base
        t = torch.from_numpy(targets[:, k])
        opt = torch.optim.Adam(net.parameters(), lr=spec.learning_rate)
        n = x.shape[0]
        epochs, err, converged = 0, 0.0, n == 0
        while not converged and epochs < spec.max_iterations:
            opt.zero_grad()
            loss = 0.5 * ((net(x)[:, 0] - t) ** 2).mean()
            loss.backward()
            opt.step()
            if spec.error_measure == "after-epoch":
                with torch.no_grad():
                    loss = 0.5 * ((net(x)[:, 0] - t) ** 2).mean()
            epochs += 1
            err = float(loss.detach())
            converged = err < spec.error_limit
        report.epochs[k], report.error[k], report.converged[k] = epochs, err, converged
        if chain:
            with torch.no_grad():
                U[:, k] = net(x)[:, 0].numpy()
    state.params[:] = to_arrays(nets)
    return report
