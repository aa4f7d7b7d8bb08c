"""A radial-basis-function network per joint: the other learner of MODEL.md section 7 ("other network types and
activation functions could improve the results"), under the same training process and re-training queue.

Joint k's network, on its inputs x (``r/V_m, phi/180``, and in the dependent structure the commands of joints
0..k-1, as for the Gaussian MLP)::

    y(x) = sum_p w_p exp(-|x - c_p|^2 / (2 s^2))

with one centre ``c_p`` per training sample (its inputs), width ``s = network.rbf_width`` and weights from the
regularized interpolation ``(K + lambda I) w = t`` (``K_pq`` the basis of sample q at centre p, ``lambda =
network.rbf_ridge``, t the joint's normalized commands). A training call fits the whole set at once (reported
as one epoch) and "converges" by the MLP's own criterion: the mean of 0.5 err^2 over the set is below
``network.error_limit``. So the set, the re-training queue and the removal of a failed sample work exactly as
for the MLP; what fails here is a set that asks two nearby inputs for far-apart commands (the incoherence of
MODEL.md section 4), which the ridge cannot interpolate.

The state is a function of the training set (a call refits from scratch), so a checkpoint holds nothing
more than the set, and a resumed run refits to the same numbers. The linear solve is LAPACK's (numpy): the
same numbers on the same numpy build. Dependent structure at prediction: chained, as the MLP's.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np

from motionlearn.learning.nn.state import (
    TrainReport,
    as_matrix,
    base_width,
    joint_inputs,
    joint_x,
    new_report,
    prediction_arrays,
    upstream_work,
)
from motionlearn.core.spec import RbfNetworkSpec

__all__ = ["RbfState", "rbf_predict", "rbf_train", "rbf_bytes", "load_rbf_bytes"]


@dataclass(eq=False)
class RbfState:
    """Per joint: the centres [m, n_in] and weights [m] (empty before the first fit)."""

    joints: int
    structure: str
    width: float
    ridge: float
    centres: list[np.ndarray] = field(default_factory=list)
    weights: list[np.ndarray] = field(default_factory=list)
    base: int = 2  # the shared inputs' width (``nn.state.base_width``)

    def __post_init__(self) -> None:
        self.in_features = joint_inputs(self.joints, self.structure, self.base)
        if not self.centres:
            self.centres = [np.zeros((0, int(n))) for n in self.in_features]
            self.weights = [np.zeros(0) for _ in range(self.joints)]

    @classmethod
    def empty(cls, joints: int, spec: RbfNetworkSpec) -> RbfState:
        return cls(joints, spec.structure, float(spec.rbf_width), float(spec.rbf_ridge), base=base_width(joints, spec))


def _basis(x: np.ndarray, centres: np.ndarray, width: float) -> np.ndarray:
    """[n, m]: exp(-|x_i - c_p|^2 / (2 s^2)), the squared distance summed in input order."""
    d2 = np.zeros((x.shape[0], centres.shape[0]))
    for c in range(x.shape[1]):
        diff = x[:, c][:, None] - centres[:, c][None, :]
        d2 += diff * diff
    return np.exp(-d2 / (2.0 * width * width))


def rbf_train(state: RbfState, inputs, upstream, targets, spec: RbfNetworkSpec) -> TrainReport:
    """Fit every joint's network to the set (in place); ``nn.train``'s signature and report."""
    inputs = np.ascontiguousarray(inputs, dtype=np.float64)
    n = inputs.shape[0]
    inputs = as_matrix(inputs, n, state.base, "inputs")
    targets = as_matrix(targets, n, state.joints, "targets")
    U = upstream_work(state, n, upstream, chain=False)  # the dependent structure trains on upstream commands
    report = new_report(state.joints)
    for k in range(state.joints):
        X = joint_x(inputs, U, int(state.in_features[k]))
        if n == 0:
            state.centres[k], state.weights[k] = X.copy(), np.zeros(0)
            report.converged[k] = True
            continue
        K = _basis(X, X, state.width)
        A = K + state.ridge * np.eye(n)
        try:
            w = np.linalg.solve(A, targets[:, k])
        except np.linalg.LinAlgError:  # singular (no ridge, two samples at one input): the least-squares fit
            w = np.linalg.lstsq(A, targets[:, k], rcond=None)[0]
        err = targets[:, k] - K @ w
        state.centres[k], state.weights[k] = X.copy(), w
        report.epochs[k] = 1
        report.error[k] = float(np.mean(0.5 * err * err))
        report.converged[k] = bool(report.error[k] < spec.error_limit)
    return report


def rbf_predict(state: RbfState, inputs, upstream=None) -> np.ndarray:
    """Normalized commands [n, joints]; dependent: chained unless ``upstream`` is given (``nn.predict``'s)."""
    inputs, U, chain, out = prediction_arrays(state, inputs, upstream)
    for k in range(state.joints):
        X = joint_x(inputs, out if chain else U, int(state.in_features[k]))
        out[:, k] = _basis(X, state.centres[k], state.width) @ state.weights[k] if len(state.weights[k]) else 0.0
    return out


def rbf_bytes(state: RbfState) -> bytes:
    """The ``weights`` artifact of an RBF run: an ``.npz`` of every joint's centres and weights (no pickle)."""
    buf = io.BytesIO()
    arrays = {f"centres_{k}": c for k, c in enumerate(state.centres)}
    arrays.update({f"weights_{k}": w for k, w in enumerate(state.weights)})
    arrays["meta"] = np.array([state.width, state.ridge])
    np.savez(buf, **arrays)
    return buf.getvalue()


def load_rbf_bytes(data: bytes, joints: int, spec: RbfNetworkSpec) -> RbfState:
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        state = RbfState.empty(joints, spec)
        state.centres = [np.array(npz[f"centres_{k}"]) for k in range(joints)]
        state.weights = [np.array(npz[f"weights_{k}"]) for k in range(joints)]
    return state
