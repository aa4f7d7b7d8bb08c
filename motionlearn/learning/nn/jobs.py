"""Jobs for the lane kernel: one joint of one call, its net padded to NIN inputs, its set.

A job's parameters (and velocity) are the joint's in state layout with W1 widened to NIN
columns (zeros where the joint has fewer inputs), so every job of an architecture has the same
size S = joint_size(NIN, h1, h2) and lanes can hold any of them (``rule`` module doc).
"""

from __future__ import annotations

import numpy as np

from motionlearn.learning.nn.state import NetworkState, joint_size


def aligned(size: int, dtype, align: int = 64) -> np.ndarray:
    """Zeros starting on a cache line (vector loads then never split a line)."""
    itemsize = np.dtype(dtype).itemsize
    buf = np.zeros(size + align // itemsize, dtype)
    start = (-buf.ctypes.data % align) // itemsize
    return buf[start : start + size]


def pack_joints(state: NetworkState, NIN: int, dtype) -> tuple[np.ndarray, np.ndarray]:
    """[joints, S] padded parameters and velocity of every joint of ``state``, in ``dtype``."""
    h1, h2 = state.hidden
    S = joint_size(NIN, h1, h2)
    JP, JV = np.zeros((state.joints, S), dtype), np.zeros((state.joints, S), dtype)
    for k in range(state.joints):
        n_in, o, end = int(state.in_features[k]), int(state.offsets[k]), int(state.offsets[k + 1])
        for src, dst in ((state.params, JP), (state.velocity, JV)):
            dst[k, : h1 * NIN].reshape(h1, NIN)[:, :n_in] = src[o : o + h1 * n_in].reshape(h1, n_in)
            dst[k, h1 * NIN :] = src[o + h1 * n_in : end]
    return JP, JV


def unpack_joint(state: NetworkState, k: int, jp: np.ndarray, jv: np.ndarray, NIN: int) -> None:
    """Joint k's padded parameters and velocity back into ``state`` (float64)."""
    h1 = state.hidden[0]
    n_in, o, end = int(state.in_features[k]), int(state.offsets[k]), int(state.offsets[k + 1])
    for src, dst in ((jp, state.params), (jv, state.velocity)):
        dst[o : o + h1 * n_in] = src[: h1 * NIN].reshape(h1, NIN)[:, :n_in].reshape(-1)
        dst[o + h1 * n_in : end] = src[h1 * NIN :]


def job_inputs(inputs: np.ndarray, U: np.ndarray, in_features: np.ndarray, NIN: int, dtype) -> np.ndarray:
    """[joints, n, NIN]: joint k's input rows ``inputs | U[:, :k]`` (``inputs``: the B shared columns),
    zero-padded to NIN columns."""
    (n, B), joints = inputs.shape, in_features.shape[0]
    X = np.zeros((joints, n, NIN), dtype)
    X[:, :, :B] = inputs
    for k in range(joints):
        X[k, :, B : int(in_features[k])] = U[:, : int(in_features[k]) - B]
    return X
