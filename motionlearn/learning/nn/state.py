"""The networks' parameters as flat float64 arrays, and a training call's report.

Parameter layout (``NetworkState.params``), joint after joint, each joint::

    W1 [h1, n_in]  row-major (torch nn.Linear layout: [out, in])
    b1 [h1]
    W2 [h2, h1]
    b2 [h2]
    W3 [1, h2]     the linear output neuron
    b3 [1]

with ``n_in = B`` (independent) or ``B + k`` for joint k (dependent: inputs
``r/V_m, phi/180, u_0 .. u_(k-1)``), where the base width B is 2, or ``2 + joints``
with ``network.pose_inputs`` (inputs ``r/V_m, phi/180, q0_0/gamma .. q0_(N-1)/gamma``
before the upstream commands; MODEL.md section 7, level 1b from a pose). No
padding: ``offsets[k]`` is where joint k starts. Initialization draws the whole
flat vector with one
``rng.uniform(-init_range, init_range, size)`` call, i.e. in exactly this
layout order (joint 0's W1 row by row, b1, W2, b2, W3, b3, then joint 1 ...).
``velocity`` has the same layout and holds the previous weight change of the
momentum rule; it is only maintained when ``momentum > 0``.

The library's options (MODEL.md section 3; ``MlpNetworkSpec``):

- ``init_rule = "nguyen-widrow"``: the same one call draws U(-0.7, 0.7), then every layer of
  every joint's net (its weights and biases together: [W1 | b1], [W2 | b2], [W3 | b3]) is rescaled,
  ``w = beta * w / norm``, to the Euclidean norm ``beta = 0.7 * h^(1/n)`` of the whole layer, with h
  the net's hidden neurons and n its inputs, bias neurons counted: ``h = (h1 + 1) + (h2 + 1)``,
  ``n = n_in + 1`` (``nguyen_widrow_beta``; one beta for every layer, the output layer's included:
  our reading of MODEL.md's sentence, not checked against the library's code);
- ``output = "gaussian"``: the output neuron is the hidden layers' Gaussian; the trainer fits
  ``(q/gamma_m + 1) / 2`` and ``predict`` returns ``2 y - 1`` (``state.output``);
- ``momentum_memory``: MODEL.md says the library's memory starts at 0 and its first update adds
  ``momentum * w``; our reading is a memory of the previous *weight*, not of the previous change,
  so that update adds ``momentum * (w - 0)``: "first-update-jump" starts
  ``velocity`` at the initial weights (``init``), "jump-every-call" sets it to the current weights
  at the start of every training call (``start_call``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from motionlearn.core.spec import MlpNetworkSpec, NetworkBase


def base_width(joints: int, spec: NetworkBase) -> int:
    """The inputs every joint's network shares (``NetworkBase.shared_inputs``)."""
    return spec.shared_inputs(joints)


def joint_inputs(joints: int, structure: str, base: int = 2) -> np.ndarray:
    """Input width of every joint's network: ``base``, or ``base + k`` in the dependent structure."""
    if structure == "dependent":
        return base + np.arange(joints, dtype=np.int64)
    return np.full(joints, base, dtype=np.int64)


def joint_size(n_in: int, h1: int, h2: int) -> int:
    """Parameters of one joint's net: W1, b1, W2, b2, W3, b3."""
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
    base: int = 2  # the shared inputs' width (base_width)
    output: str = "linear"  # the output neuron (MlpNetworkSpec.output): "linear" or "gaussian"
    in_features: np.ndarray = field(init=False)
    offsets: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        h1, h2 = self.hidden
        self.hidden = (int(h1), int(h2))
        self.base = int(self.base)
        self.in_features = joint_inputs(self.joints, self.structure, self.base)
        sizes = [joint_size(int(n), h1, h2) for n in self.in_features]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        total = int(self.offsets[-1])
        for name in ("params", "velocity"):
            arr = getattr(self, name)
            if arr.shape != (total,) or arr.dtype != np.float64 or not arr.flags.c_contiguous:
                raise ValueError(f"{name} must be a contiguous float64 vector of {total} values, got {arr.shape}")

    @classmethod
    def zeros(cls, joints: int, spec: MlpNetworkSpec) -> NetworkState:
        base = base_width(joints, spec)
        total = sum(joint_size(int(n), *spec.hidden) for n in joint_inputs(joints, spec.structure, base))
        return cls(joints, spec.hidden, spec.sigma, spec.structure, np.zeros(total), np.zeros(total), base, spec.output)

    @classmethod
    def init(cls, rng: np.random.Generator, joints: int, spec: MlpNetworkSpec) -> NetworkState:
        """U(-init_range, init_range) weights, drawn in layout order in one call; zero velocity (the library's
        options: the module doc)."""
        state = cls.zeros(joints, spec)
        if spec.init_rule == "nguyen-widrow":
            state.params[:] = rng.uniform(-NGUYEN_WIDROW_RANGE, NGUYEN_WIDROW_RANGE, state.params.size)
            state.rescale_nguyen_widrow()
        else:
            state.params[:] = rng.uniform(-spec.init_range, spec.init_range, state.params.size)
        if spec.momentum > 0 and spec.momentum_memory == "first-update-jump":
            state.velocity[:] = state.params  # the remembered previous weight is 0: w - 0
        return state

    def rescale_nguyen_widrow(self) -> None:
        """Every layer of every joint's net to the norm ``nguyen_widrow_beta`` (module doc), in place."""
        h1, h2 = self.hidden
        for k in range(self.joints):
            beta = nguyen_widrow_beta(int(self.in_features[k]), h1, h2)
            W1, b1, W2, b2, W3, b3 = self.layers(k)
            for W, b in ((W1, b1), (W2, b2), (W3, b3)):
                norm = math.sqrt(float(np.sum(W * W)) + float(np.sum(b * b)))
                W[...] = beta * W / norm
                b[...] = beta * b / norm

    def copy(self) -> NetworkState:
        return NetworkState(
            self.joints,
            self.hidden,
            self.sigma,
            self.structure,
            self.params.copy(),
            self.velocity.copy(),
            self.base,
            self.output,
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

    def grown(self, rng: np.random.Generator, init_range: float) -> NetworkState:
        """The same networks with one more neuron in each hidden layer, computing the same function.

        Per joint, in layout order: the new first-layer neuron's incoming weights and bias, then the new
        second-layer neuron's incoming weights (from every first-layer neuron, the new one last) and bias, are
        drawn U(-init_range, init_range) in one ``rng.uniform`` call per joint, joint after joint; the weights
        from the new first-layer neuron into the old second-layer neurons and from the new second-layer
        neuron into the output are 0, so every output is unchanged (bit for bit: the sums only gain terms
        0 * z). The momentum buffers grow with zeros. (MODEL.md section 7, "adapt the network configuration".)
        """
        h1, h2 = self.hidden
        size = int(sum(joint_size(int(n), h1 + 1, h2 + 1) for n in self.in_features))
        out = NetworkState(
            self.joints,
            (h1 + 1, h2 + 1),
            self.sigma,
            self.structure,
            np.zeros(size),
            np.zeros(size),
            self.base,
            self.output,
        )
        for k in range(self.joints):
            n_in = int(self.in_features[k])
            fresh = rng.uniform(-init_range, init_range, n_in + 1 + (h1 + 1) + 1)
            for which in ("params", "velocity"):
                W1, b1, W2, b2, W3, b3 = self.layers(k, which)
                V1, c1, V2, c2, V3, c3 = out.layers(k, which)
                V1[:h1], c1[:h1], V2[:h2, :h1], c2[:h2], V3[:, :h2], c3[:] = W1, b1, W2, b2, W3, b3
                if which == "params":
                    V1[h1], c1[h1] = fresh[:n_in], fresh[n_in]
                    V2[h2], c2[h2] = fresh[n_in + 1 : n_in + 2 + h1], fresh[-1]
        return out

    def check(self, spec: MlpNetworkSpec) -> None:
        """The architecture in ``spec`` must be this state's (training options may differ)."""
        if (tuple(spec.hidden), spec.structure) != (self.hidden, self.structure):
            raise ValueError(
                f"state is hidden {self.hidden}, {self.structure}; "
                f"spec asks hidden {tuple(spec.hidden)}, {spec.structure}"
            )
        if spec.sigma != self.sigma:
            raise ValueError(f"state has sigma {self.sigma}, spec {spec.sigma}")
        if spec.output != self.output:
            raise ValueError(f"state has a {self.output} output neuron, spec {spec.output}")
        if base_width(self.joints, spec) != self.base:
            raise ValueError(
                f"state has {self.base} shared inputs, spec {base_width(self.joints, spec)} "
                f"(network.pose_inputs = {spec.pose_inputs})"
            )


NGUYEN_WIDROW_RANGE = 0.7
"""Nguyen-Widrow's first draw: U(-0.7, 0.7) (then rescaled: the draw's range cancels but for rounding)."""


def nguyen_widrow_beta(n_in: int, h1: int, h2: int) -> float:
    """Every layer's norm under Nguyen-Widrow: ``0.7 * h^(1/n)``, h = the hidden neurons (h1 + 1) + (h2 + 1) and
    n = the inputs n_in + 1, bias neurons counted (MODEL.md section 3)."""
    return 0.7 * float((h1 + 1) + (h2 + 1)) ** (1.0 / float(n_in + 1))


def start_call(state: NetworkState, spec: MlpNetworkSpec) -> None:
    """What a training call does first: with ``momentum_memory = "jump-every-call"`` (and momentum), the
    remembered previous weight restarts at 0, so the call's first update adds ``momentum * w`` (module doc)."""
    if spec.momentum > 0 and spec.momentum_memory == "jump-every-call":
        state.velocity[:] = state.params


def output_targets(targets: np.ndarray, output: str) -> np.ndarray:
    """What the output neuron is trained on: the normalized commands, or (q/gamma_m + 1) / 2 for a Gaussian one
    (a new array; ``targets`` is not changed)."""
    return (targets + 1.0) * 0.5 if output == "gaussian" else targets


@dataclass
class TrainReport:
    """Per joint: epochs used in this call, final epoch error, whether it fell below e_NN."""

    epochs: np.ndarray  # int64[joints]
    error: np.ndarray  # float64[joints]
    converged: np.ndarray  # bool[joints]

    @property
    def all_converged(self) -> bool:
        return bool(self.converged.all())


def new_report(joints: int) -> TrainReport:
    return TrainReport(np.zeros(joints, np.int64), np.zeros(joints), np.zeros(joints, np.bool_))


def as_matrix(a, n: int, cols: int, name: str) -> np.ndarray:
    """``a`` as a contiguous float64 [n, cols] array, or a ValueError naming it."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.shape != (n, cols):
        raise ValueError(f"{name} must have shape ({n}, {cols}), got {a.shape}")
    return a


def prediction_arrays(state, inputs, upstream) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray]:
    """A prediction's (inputs [n, base], upstream commands [n, joints], whether the dependent structure chains,
    outputs [n, joints] zeroed): chained unless ``upstream`` is given (``predict`` of every learner)."""
    inputs = np.ascontiguousarray(inputs, dtype=np.float64)
    n = inputs.shape[0]
    inputs = as_matrix(inputs, n, state.base, "inputs")
    chain = state.structure == "dependent" and upstream is None
    U = np.zeros((n, state.joints)) if upstream is None else as_matrix(upstream, n, state.joints, "upstream")
    return inputs, U, chain, np.zeros((n, state.joints))


def upstream_work(state: NetworkState, n: int, upstream, chain: bool) -> np.ndarray:
    """A private copy of the upstream commands (the kernel writes it when chaining)."""
    if state.structure != "dependent" or chain or upstream is None:
        if state.structure == "dependent" and not chain and upstream is None:
            raise ValueError("the dependent structure trains on upstream commands: pass upstream")
        return np.zeros((n, state.joints))
    return as_matrix(upstream, n, state.joints, "upstream").copy()


def joint_x(inputs: np.ndarray, U: np.ndarray, n_in: int) -> np.ndarray:
    """Joint inputs ``inputs | U[:, :n_in - B]`` (B = the shared inputs' width: the first n_in - B upstream
    commands)."""
    return np.hstack([inputs, U[:, : n_in - inputs.shape[1]]])
