"""The faithful rule as a plain numpy per-pattern loop: the oracle the compiled kernels are tested against.

Clear and slow (~100x the kernels); the same semantics as ``motionlearn.learning.nn.train`` (its module
doc lists the choices), with numpy's exp, so results agree with the kernels to ~1e-15 per step.
"""

from __future__ import annotations

import numpy as np

from motionlearn.learning.nn.state import (
    NetworkState,
    TrainReport,
    joint_x,
    new_report,
    output_targets,
    start_call,
    upstream_work,
)
from motionlearn.core.spec import MlpNetworkSpec


def _gauss(a: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-(a * a) / (2.0 * sigma * sigma))


def forward_reference(layers, x: np.ndarray, sigma: float, output: str = "linear"):
    """(a1, z1, a2, z2, y) of one net (``NetworkState.layers``) on one input row (``output = "gaussian"``: y is
    the Gaussian output neuron's value, in [0, 1])."""
    W1, b1, W2, b2, W3, b3 = layers
    a1 = W1 @ x + b1
    z1 = _gauss(a1, sigma)
    a2 = W2 @ z1 + b2
    z2 = _gauss(a2, sigma)
    y = float(W3[0] @ z2 + b3[0])
    if output == "gaussian":
        y = float(_gauss(np.float64(y), sigma))
    return a1, z1, a2, z2, y


def reference_step(layers, velocity, x, target, sigma, lr, momentum=0.0, library=False, output="linear") -> float:
    """One online update (in place) of one net on one pattern; returns 0.5 * err^2 before it.

    ``layers``/``velocity``: (W1, b1, W2, b2, W3, b3) arrays as NetworkState.layers gives; ``output =
    "gaussian"``: a Gaussian output neuron, ``target`` in its [0, 1].
    """
    W1, b1, W2, b2, W3, b3 = layers
    a1, z1, a2, z2, y = forward_reference(layers, x, sigma, output)
    err = target - y
    d_out = err
    if output == "gaussian":  # the output neuron's derivative g'(a3) = -a3 / sigma^2 * g(a3)
        a3 = float(W3[0] @ z2 + b3[0])
        d_out = err * (-a3 / sigma**2 * y)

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
    return 0.5 * err * err


def predict_reference(state: NetworkState, inputs, upstream=None) -> np.ndarray:
    """Plain numpy forward pass of every joint (same semantics as ``predict``)."""
    inputs = np.asarray(inputs, dtype=np.float64)
    n = inputs.shape[0]
    out = np.zeros((n, state.joints))
    U = out if (upstream is None) else np.asarray(upstream, dtype=np.float64)
    for k in range(state.joints):
        X = joint_x(inputs, U, int(state.in_features[k]))
        layers = state.layers(k)
        y = np.array([forward_reference(layers, X[p], state.sigma, state.output)[4] for p in range(n)])
        out[:, k] = 2.0 * y - 1.0 if state.output == "gaussian" else y
    return out


def train_reference(state: NetworkState, inputs, upstream, targets, spec: MlpNetworkSpec) -> TrainReport:
    """The faithful rule as a plain numpy per-pattern loop: same results as ``train``, ~100x slower."""
    state.check(spec)
    inputs = np.asarray(inputs, dtype=np.float64)
    targets = output_targets(np.asarray(targets, dtype=np.float64), spec.output)
    n = inputs.shape[0]
    chain = state.structure == "dependent" and spec.dependent_inputs == "network"
    U = upstream_work(state, n, upstream, chain)
    report = new_report(state.joints)
    library = spec.update_order == "library"
    start_call(state, spec)
    for k in range(state.joints):
        X = joint_x(inputs, U, int(state.in_features[k]))
        layers, velocity = state.layers(k), state.layers(k, "velocity")
        epochs, err, converged = 0, 0.0, n == 0
        while not converged and epochs < spec.max_iterations:
            errors = [
                reference_step(layers, velocity, X[p], targets[p, k], state.sigma, spec.learning_rate,
                               spec.momentum, library, spec.output)
                for p in range(n)
            ]  # fmt: skip
            if spec.error_measure == "after-epoch":
                outputs = [forward_reference(layers, X[p], state.sigma, spec.output)[4] for p in range(n)]
                errors = [0.5 * (targets[p, k] - y) ** 2 for p, y in enumerate(outputs)]
            epochs += 1
            err = float(np.mean(errors))
            converged = err < spec.error_limit
        report.epochs[k], report.error[k], report.converged[k] = epochs, err, converged
        if chain:
            y = np.array([forward_reference(layers, X[p], state.sigma, spec.output)[4] for p in range(n)])
            U[:, k] = 2.0 * y - 1.0 if spec.output == "gaussian" else y
    return report
