"""A plain-numba lane kernel, measured against the vector one (issue 12, item 4): not product code.

The same rule as ``motionlearn.learning.nn.kernels.rule`` (textbook or library order, momentum, float64,
no fused multiply-add) on W nets side by side, written the plain way: ``[param, lane]`` arrays
and the lane loop innermost in every operation (W a compile-time constant), so LLVM's
vectorizers are left to find the vectors, with no vector type, no intrinsics and no alias
metadata. All W nets train on their own set of the same size for a fixed number of epochs (the
bench's setting: no stops), so it needs none of the job bookkeeping. ``bench.trainer`` times it
beside the lane kernel and checks that it gives the scalar kernel's numbers bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from motionlearn.learning.nn.kernels.vector import exp_nonpositive_scalar
from motionlearn.learning.nn.state import NetworkState, joint_size


def make_plain(W: int, H1: int, H2: int, NIN: int):
    ob1 = H1 * NIN
    ow2 = ob1 + H1
    ob2 = ow2 + H2 * H1
    ow3 = ob2 + H2
    ob3 = ow3 + H2

    @njit(cache=True, nogil=True)
    def plain(P, V, X, T, epochs, lr, mom, use_mom, library, inv_s2):
        """P, V: [S, W]; X: [n, NIN, W]; T: [n, W]. Returns the last epoch's error per lane."""
        n = X.shape[0]
        nh = -0.5 * inv_s2
        A1, Z1, BK = np.zeros((H1, W)), np.zeros((H1, W)), np.zeros((H1, W))
        A2, Z2, D2 = np.zeros((H2, W)), np.zeros((H2, W)), np.zeros((H2, W))
        y, d, g, tot = np.zeros(W), np.zeros(W), np.zeros(W), np.zeros(W)
        for _ in range(epochs):
            tot[:] = 0.0
            for p in range(n):
                for i in range(H1):
                    for lane in range(W):
                        A1[i, lane] = P[ob1 + i, lane]
                    for c in range(NIN):
                        for lane in range(W):
                            A1[i, lane] = A1[i, lane] + P[i * NIN + c, lane] * X[p, c, lane]
                for i in range(H1):
                    for lane in range(W):
                        Z1[i, lane] = exp_nonpositive_scalar(A1[i, lane] * A1[i, lane] * nh)
                for j in range(H2):
                    for lane in range(W):
                        A2[j, lane] = P[ob2 + j, lane]
                    for i in range(H1):
                        for lane in range(W):
                            A2[j, lane] = A2[j, lane] + P[ow2 + j * H1 + i, lane] * Z1[i, lane]
                for j in range(H2):
                    for lane in range(W):
                        Z2[j, lane] = exp_nonpositive_scalar(A2[j, lane] * A2[j, lane] * nh)
                for lane in range(W):
                    y[lane] = P[ob3, lane]
                for j in range(H2):
                    for lane in range(W):
                        y[lane] = y[lane] + P[ow3 + j, lane] * Z2[j, lane]
                for lane in range(W):
                    d[lane] = T[p, lane] - y[lane]
                    tot[lane] = tot[lane] + 0.5 * d[lane] * d[lane]
                    g[lane] = lr * d[lane]
                for j in range(H2):
                    for lane in range(W):
                        w = P[ow3 + j, lane]
                        dw = g[lane] * Z2[j, lane]
                        if use_mom:
                            dw = dw + mom * V[ow3 + j, lane]
                            V[ow3 + j, lane] = dw
                        wn = w + dw
                        P[ow3 + j, lane] = wn
                        if library:
                            w = wn
                        D2[j, lane] = (-A2[j, lane] * inv_s2 * Z2[j, lane]) * w * d[lane]
                for lane in range(W):
                    dw = g[lane]
                    if use_mom:
                        dw = dw + mom * V[ob3, lane]
                        V[ob3, lane] = dw
                    P[ob3, lane] = P[ob3, lane] + dw
                BK[:, :] = 0.0
                for j in range(H2):
                    for i in range(H1):
                        q = ow2 + j * H1 + i
                        for lane in range(W):
                            w = P[q, lane]
                            dw = (lr * D2[j, lane]) * Z1[i, lane]
                            if use_mom:
                                dw = dw + mom * V[q, lane]
                                V[q, lane] = dw
                            wn = w + dw
                            P[q, lane] = wn
                            if library:
                                w = wn
                            BK[i, lane] = BK[i, lane] + w * D2[j, lane]
                    for lane in range(W):
                        dw = lr * D2[j, lane]
                        if use_mom:
                            dw = dw + mom * V[ob2 + j, lane]
                            V[ob2 + j, lane] = dw
                        P[ob2 + j, lane] = P[ob2 + j, lane] + dw
                for i in range(H1):
                    for lane in range(W):
                        gi = lr * ((-A1[i, lane] * inv_s2 * Z1[i, lane]) * BK[i, lane])
                        for c in range(NIN):
                            dw = gi * X[p, c, lane]
                            if use_mom:
                                dw = dw + mom * V[i * NIN + c, lane]
                                V[i * NIN + c, lane] = dw
                            P[i * NIN + c, lane] = P[i * NIN + c, lane] + dw
                        dw = gi
                        if use_mom:
                            dw = dw + mom * V[ob1 + i, lane]
                            V[ob1 + i, lane] = dw
                        P[ob1 + i, lane] = P[ob1 + i, lane] + dw
        return tot / n

    return plain


def train_plain(states: list[NetworkState], k: int, inputs, targets, spec, epochs: int, W: int) -> None:
    """Joint k of each of W states (one lane each) for ``epochs`` epochs on its own (inputs, targets)."""
    h1, h2 = states[0].hidden
    n_in = int(states[0].in_features[k])
    S = joint_size(n_in, h1, h2)
    P, V = np.zeros((S, W)), np.zeros((S, W))
    X, T = np.zeros((inputs[0].shape[0], n_in, W)), np.zeros((inputs[0].shape[0], W))
    for lane, state in enumerate(states):
        o = int(state.offsets[k])
        P[:, lane], V[:, lane] = state.params[o : o + S], state.velocity[o : o + S]
        X[:, :, lane] = np.hstack([inputs[lane], targets[lane][:, : n_in - 2]])
        T[:, lane] = targets[lane][:, k]
    fn = make_plain(W, h1, h2, n_in)
    fn(P, V, X, T, epochs, float(spec.learning_rate), float(spec.momentum), spec.momentum != 0.0,
       spec.update_order == "library", 1.0 / (float(spec.sigma) ** 2))  # fmt: skip
    for lane, state in enumerate(states):
        o = int(state.offsets[k])
        state.params[o : o + S], state.velocity[o : o + S] = P[:, lane], V[:, lane]
