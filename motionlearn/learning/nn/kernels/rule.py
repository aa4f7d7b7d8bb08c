"""The update rule, written once: one pattern's forward pass, error, back-propagation and update.

Every compiled kernel inlines ``pattern`` (the scalar kernel with W = 1 lane, the lane kernels
with W = 2, 4 or 8 nets side by side); the numpy reference (``motionlearn.learning.nn.reference``) is
the separate oracle. MODEL.md section 3, with ``g(a) = exp(-a^2 / (2 sigma^2))``,
``g'(a) = -a / sigma^2 * g(a)``, ``err = target - y``::

    delta_out = err                      (a linear output neuron, y = a3)
    delta_out = err * g'(a3)             (gauss_out: a Gaussian one, y = g(a3); network.output)
    delta_2[j] = g'(a2[j]) * W3[j] * delta_out
    delta_1[i] = g'(a1[i]) * sum_j W2[j, i] * delta_2[j]
    dw = lr * delta * input + momentum * previous_dw;  w += dw   (biases: input 1)

"textbook": all deltas from the pre-update weights; "library": layer by layer from the output,
each layer updated before the deltas of the layer below are computed from it.

Lane layout: parameter q of a lane's net (joint layout of ``state``: W1 [h1, NIN], b1, W2,
b2, W3, b3) is at ``P[pb + q * W + lane]``; input c of the pattern at ``X[xb + c * W + lane]``,
its target at ``T[tb + lane]``; the scratch arrays hold unit u of the layer at ``u * W + lane``.
A net with fewer inputs than NIN has zero input columns and zero weights there: zero inputs add
exact zeros at the end of the sums and never move those weights. With W = 1 and pb a joint's
offset in ``state.params`` this is the state's own layout.

Sums run in a fixed order (bias, then inputs in index order) and no multiply-add is fused
unless ``fused`` (the "-fma" precision options), so every lane computes, bit for bit, what the
one-lane kernel computes.
"""

from __future__ import annotations

from numba import njit

from motionlearn.learning.nn.kernels.vector import (
    ACT1,
    ACT2,
    BACK1,
    DELTA2,
    INPUT,
    PARAMS,
    SUM1,
    SUM2,
    TARGET,
    VELOCITY,
    madd,
    vexp,
    vload,
    vsplat,
    vstore,
)


@njit(cache=True, inline="always")
def pattern(P, V, pb, X, xb, T, tb, A1, Z1, BK, A2, Z2, D2, W, NIN, h1, h2, lr, mom, use_mom, library, inv_s2,
            update, fused, gauss_out):  # fmt: skip
    """One pattern on W nets at once: forward pass; with ``update`` the online update (in place).

    Returns (y, e): the outputs before the update and their error terms 0.5 err^2 (``gauss_out``: y = g(a3),
    in the output neuron's [0, 1]).
    """
    ob1 = h1 * NIN  # where b1, W2, b2, W3, b3 start (W1 at 0), in units of W
    ow2 = ob1 + h1
    ob2 = ow2 + h2 * h1
    ow3 = ob2 + h2
    ob3 = ow3 + h2
    vlr = vsplat(lr, P, W)
    vmom = vsplat(mom, P, W)
    vinv = vsplat(inv_s2, P, W)
    vnh = vsplat(-0.5 * inv_s2, P, W)
    # forward: sums in a fixed order (bias, then inputs in order); the activations have loops
    # of their own so that independent exponentials overlap
    for i in range(h1):
        s = vload(P, pb + (ob1 + i) * W, W, PARAMS)
        row = pb + i * NIN * W
        for c in range(NIN):
            s = madd(vload(P, row + c * W, W, PARAMS), vload(X, xb + c * W, W, INPUT), s, fused)
        vstore(A1, i * W, s, SUM1)
    for i in range(h1):
        s = vload(A1, i * W, W, SUM1)
        vstore(Z1, i * W, vexp(s * s * vnh, fused), ACT1)
    for j in range(h2):
        s = vload(P, pb + (ob2 + j) * W, W, PARAMS)
        row = pb + (ow2 + j * h1) * W
        for i in range(h1):
            s = madd(vload(P, row + i * W, W, PARAMS), vload(Z1, i * W, W, ACT1), s, fused)
        vstore(A2, j * W, s, SUM2)
    for j in range(h2):
        s = vload(A2, j * W, W, SUM2)
        vstore(Z2, j * W, vexp(s * s * vnh, fused), ACT2)
    y = vload(P, pb + ob3 * W, W, PARAMS)
    for j in range(h2):  # never fused, in every precision
        y = y + vload(P, pb + (ow3 + j) * W, W, PARAMS) * vload(Z2, j * W, W, ACT2)
    a3 = y  # the output neuron's sum
    if gauss_out:
        y = vexp(a3 * a3 * vnh, fused)
    d = vload(T, tb, W, TARGET) - y
    e = vsplat(0.5, P, W) * d * d
    if not update:
        return y, e
    if gauss_out:  # delta_out = err * g'(a3); the linear neuron's is err itself
        d = d * (-a3 * vinv * y)
    # output neuron; delta_2 from its old (textbook) or new (library) weights
    g = vlr * d
    for j in range(h2):
        k = pb + (ow3 + j) * W
        w = vload(P, k, W, PARAMS)
        z2 = vload(Z2, j * W, W, ACT2)
        dw = g * z2
        if use_mom:
            dw = madd(vmom, vload(V, k, W, VELOCITY), dw, fused)
            vstore(V, k, dw, VELOCITY)
        wn = w + dw
        vstore(P, k, wn, PARAMS)
        if library:
            w = wn
        vstore(D2, j * W, (-vload(A2, j * W, W, SUM2) * vinv * z2) * w * d, DELTA2)
    k = pb + ob3 * W
    dw = g
    if use_mom:
        dw = madd(vmom, vload(V, k, W, VELOCITY), dw, fused)
        vstore(V, k, dw, VELOCITY)
    vstore(P, k, vload(P, k, W, PARAMS) + dw, PARAMS)
    # second hidden layer, fused with the back-propagated sums of delta_1 (j in order)
    zero = vsplat(0.0, P, W)
    for i in range(h1):
        vstore(BK, i * W, zero, BACK1)
    for j in range(h2):
        dj = vload(D2, j * W, W, DELTA2)
        gj = vlr * dj
        row = pb + (ow2 + j * h1) * W
        for i in range(h1):
            k = row + i * W
            w = vload(P, k, W, PARAMS)
            z1 = vload(Z1, i * W, W, ACT1)
            if use_mom:
                dw = madd(vmom, vload(V, k, W, VELOCITY), gj * z1, fused)
                vstore(V, k, dw, VELOCITY)
                wn = w + dw
            else:
                wn = madd(gj, z1, w, fused)  # w + dw, dw = gj * z1
            vstore(P, k, wn, PARAMS)
            if library:
                w = wn
            vstore(BK, i * W, madd(w, dj, vload(BK, i * W, W, BACK1), fused), BACK1)
        k = pb + (ob2 + j) * W
        dw = gj
        if use_mom:
            dw = madd(vmom, vload(V, k, W, VELOCITY), dw, fused)
            vstore(V, k, dw, VELOCITY)
        vstore(P, k, vload(P, k, W, PARAMS) + dw, PARAMS)
    # first hidden layer
    for i in range(h1):
        gi = vlr * ((-vload(A1, i * W, W, SUM1) * vinv * vload(Z1, i * W, W, ACT1)) * vload(BK, i * W, W, BACK1))
        row = pb + i * NIN * W
        for c in range(NIN):
            k = row + c * W
            dw = gi * vload(X, xb + c * W, W, INPUT)
            if use_mom:
                dw = madd(vmom, vload(V, k, W, VELOCITY), dw, fused)
                vstore(V, k, dw, VELOCITY)
            vstore(P, k, vload(P, k, W, PARAMS) + dw, PARAMS)
        k = pb + (ob1 + i) * W
        dw = gi
        if use_mom:
            dw = madd(vmom, vload(V, k, W, VELOCITY), dw, fused)
            vstore(V, k, dw, VELOCITY)
        vstore(P, k, vload(P, k, W, PARAMS) + dw, PARAMS)
    return y, e
