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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from motionlearn.spec import NetworkSpec

__all__ = [
    "NetworkState",
    "TrainReport",
    "train",
    "train_reference",
    "predict",
    "predict_reference",
    "reference_step",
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
