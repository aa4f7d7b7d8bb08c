"""``train`` and ``predict``: the faithful trainer's entry points, and which kernel runs a call.

A call's joints train in the lanes of the lane kernel (``kernels.drivers.make_lanes``) when
two or more train under the "during-epoch" error without chaining (the source's setting);
everything else, one joint, "after-epoch", ``dependent_inputs="network"`` chaining, and
``predict``, runs on the scalar kernel. Both inline the one rule, so the results are the same
numbers bit for bit on every path (``kernels`` module doc).

Choices where MODEL.md is silent ([assumption], shared by the kernels and the reference):

- An epoch presents the patterns in set (insertion) order, no shuffling.
- "during-epoch" error = mean of each pattern's 0.5 err^2 from its forward pass just before
  its update; "after-epoch" = one extra forward pass.
- Stop after an epoch once the error is strictly below ``error_limit``, or after
  ``max_iterations`` epochs of this call: a call always runs at least one epoch (even on a set
  already learned), and the budget is per call. An empty set runs 0 epochs and counts as
  converged (error 0).
- Joints train independently, each with its own stop; ``epochs`` per joint is reported.
- The momentum term applies to biases too; ``velocity`` persists across calls (it is not
  part of the torch state_dict).
- Dependent structure, ``dependent_inputs="network"``: joint k trains on the outputs of the
  nets 0..k-1 *after* their training in the same call (chained, as at execution time); "haea"
  feeds the given commands.
- The library's options (``state`` module doc) run on every path: the Gaussian output neuron is
  a flag of the one rule (its targets are scaled here, ``output_targets``), and the momentum
  memory's jumps are the velocity a call starts from (``start_call``), so no kernel reads them.
- Sums run in a fixed order (bias, then inputs in index order); no fast-math. The kernels' exp
  is a polynomial within 1 ulp of libm (``kernels.vector.exp_nonpositive_scalar``), so kernel
  and numpy reference agree to ~1e-15 per step, not bit for bit.
"""

from __future__ import annotations

import numpy as np

from motionlearn.learning.nn.jobs import aligned, job_inputs, pack_joints, unpack_joint
from motionlearn.learning.nn.kernels import kernel, kernel_path, precision_of
from motionlearn.learning.nn.state import (
    NetworkState,
    TrainReport,
    as_matrix,
    joint_size,
    new_report,
    output_targets,
    prediction_arrays,
    start_call,
    upstream_work,
)
from motionlearn.core.spec import MlpNetworkSpec

_NO_OUTPUTS = np.zeros((0, 0))


def train(state: NetworkState, inputs, upstream, targets, spec: MlpNetworkSpec, kernel: str = "auto") -> TrainReport:
    """Train every joint's network on the set, from its current weights (MODEL.md section 3).

    ``inputs[p] = (r/V_m, phi/180)`` (and the start pose, ``state.base`` columns in all); ``targets[p, k]`` joint k's normalized command;
    ``upstream[p, k]`` the command fed to the nets of joints > k in the dependent structure
    (ignored, may be None, when independent or when ``spec.dependent_inputs == "network"``:
    then joint k is fed the chained outputs of the already trained nets 0..k-1).
    ``spec.trainer`` selects the faithful compiled trainer or the torch full-batch option;
    ``kernel`` the compiled path (``kernels.KERNELS``; all give the same float64 numbers).
    Updates ``state`` in place.
    """
    state.check(spec)
    inputs = np.ascontiguousarray(inputs, dtype=np.float64)
    n = inputs.shape[0]
    inputs = as_matrix(inputs, n, state.base, "inputs")
    targets = output_targets(as_matrix(targets, n, state.joints, "targets"), spec.output)
    chain = state.structure == "dependent" and spec.dependent_inputs == "network"
    U = upstream_work(state, n, upstream, chain)
    path = kernel_path(kernel)
    start_call(state, spec)
    if spec.trainer == "torch-batch":
        from motionlearn.learning.nn.torch_batch import train_torch_batch  # torch loads only for this option

        return train_torch_batch(state, inputs, U, targets, spec, chain)
    dtype, fused = precision_of(spec)
    if n == 0:
        report = new_report(state.joints)
        report.converged[:] = True
        return report
    args = _rule_args(spec, state.sigma, dtype)
    W = path.lanes(dtype)
    if W > 1 and state.joints > 1 and not chain and spec.error_measure == "during-epoch":
        return _train_lanes(state, inputs, U, targets, spec, args, dtype, fused, W, path.flush(dtype))
    return _train_passes(state, inputs, U, targets, spec, args, dtype, fused, chain, path.flush(dtype))


def _rule_args(spec: MlpNetworkSpec, sigma: float, dtype) -> tuple:
    """(lr, momentum, 1 / sigma^2) in the kernel's dtype."""
    return dtype(spec.learning_rate), dtype(spec.momentum), dtype(1.0 / (float(sigma) * float(sigma)))


def _train_passes(state, inputs, U, targets, spec, args, dtype, fused, chain, flush) -> TrainReport:
    """The scalar kernel over the call (in place on the state in float64; on a copy otherwise)."""
    lr, mom, inv_s2 = args
    report = new_report(state.joints)
    same = dtype == np.float64
    P = state.params if same else state.params.astype(dtype)
    V = state.velocity if same else state.velocity.astype(dtype)
    kernel("passes", 1, dtype, fused, state.hidden, flush)(
        P, V, state.offsets, state.in_features, state.hidden[0], state.hidden[1], inputs, U, targets, lr, mom,
        spec.update_order == "library", spec.error_measure == "after-epoch", float(spec.error_limit),
        int(spec.max_iterations), inv_s2, chain, _NO_OUTPUTS, report.epochs, report.error, report.converged,
        spec.output == "gaussian",
    )  # fmt: skip
    if not same:
        state.params[:] = P
        state.velocity[:] = V
    return report


def _train_lanes(state, inputs, U, targets, spec, args, dtype, fused, W, flush) -> TrainReport:
    """The call's joints as the jobs of one lane-kernel run (drained: returns when all stopped)."""
    lr, mom, inv_s2 = args
    joints, n = state.joints, inputs.shape[0]
    h1, h2 = state.hidden
    NIN = int(state.in_features.max())
    S = joint_size(NIN, h1, h2)
    JP, JV = pack_joints(state, NIN, dtype)
    XJ = job_inputs(inputs, U, state.in_features, NIN, dtype)
    TJ = np.ascontiguousarray(targets.T, dtype=dtype)
    report = new_report(joints)
    PL, VL = aligned(S * W, dtype), aligned(S * W, dtype)
    XL, TL, TOT = aligned(NIN * W, dtype), aligned(W, dtype), aligned(W, dtype)
    kernel("lanes", W, dtype, fused, state.hidden, flush, NIN)(
        PL, VL, JP.reshape(-1), JV.reshape(-1), XJ.reshape(-1), TJ.reshape(-1), n * np.arange(joints, dtype=np.int64),
        np.full(joints, n, np.int64), np.arange(joints, dtype=np.int64), 0, NIN, h1, h2, lr, mom,
        spec.update_order == "library", float(spec.error_limit), int(spec.max_iterations), inv_s2,
        np.full(W, -1, np.int64), np.zeros(W, np.int64), np.zeros(W, np.int64), TOT, XL, TL,
        report.epochs, report.error, report.converged, np.zeros(joints, np.int64), True, np.zeros(2, np.int64),
        spec.output == "gaussian",
    )  # fmt: skip
    for k in range(joints):
        unpack_joint(state, k, JP[k], JV[k], NIN)
    return report


def predict(state: NetworkState, inputs, upstream=None) -> np.ndarray:
    """Normalized commands [n, joints]; dependent: chained unless ``upstream`` commands are given."""
    inputs, U, chain, outputs = prediction_arrays(state, inputs, upstream)
    report = new_report(state.joints)
    kernel("passes", 1, np.float64, False, state.hidden, False)(
        state.params, state.velocity, state.offsets, state.in_features, state.hidden[0], state.hidden[1], inputs,
        U, outputs, 0.0, 0.0, False, False, 0.0, 0, 1.0 / (float(state.sigma) * float(state.sigma)), chain,
        outputs, report.epochs, report.error, report.converged, state.output == "gaussian",
    )  # fmt: skip
    return outputs
