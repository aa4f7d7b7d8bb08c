"""The per-joint networks as torch modules (MODEL.md section 3): what users load and run.

Training does not go through these modules (see ``motionlearn.learning.nn``);
they hold the same parameters, in float64 by default, and convert exactly to
and from the flat arrays of ``nn.NetworkState``. Their ``state_dict()``
is what the service stores::

    nets.{k}.hidden1.weight  [h1, n_in_k]   nets.{k}.hidden1.bias  [h1]
    nets.{k}.hidden2.weight  [h2, h1]       nets.{k}.hidden2.bias  [h2]
    nets.{k}.output.weight   [1, h2]        nets.{k}.output.bias   [1]

with ``n_in_k = 2`` (independent) or ``2 + k`` (dependent).
"""

from __future__ import annotations

import io

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn.utils import skip_init

from motionlearn.learning.nn.state import NetworkState, base_width, joint_inputs
from motionlearn.core.spec import MlpNetworkSpec

__all__ = [
    "JointNet",
    "ArmNetworks",
    "to_arrays",
    "from_arrays",
    "to_state",
    "state_dict_bytes",
    "load_state_dict_bytes",
]


class JointNet(nn.Module):
    """One joint's MLP: two Gaussian hidden layers exp(-x^2 / (2 sigma^2)), a linear output, biases
    (``output_neuron = "gaussian"``, ``network.output``: a Gaussian output neuron y, the command 2 y - 1)."""

    def __init__(
        self,
        in_features: int,
        hidden: tuple[int, int],
        sigma: float = 0.5,
        dtype=torch.float64,
        output_neuron: str = "linear",
    ):
        super().__init__()
        h1, h2 = hidden
        self.sigma = float(sigma)
        self.output_neuron = output_neuron
        # skip_init: no draw from torch's global generator (weights come from NetworkState / a state_dict)
        self.hidden1 = skip_init(nn.Linear, in_features, h1, dtype=dtype)
        self.hidden2 = skip_init(nn.Linear, h1, h2, dtype=dtype)
        self.output = skip_init(nn.Linear, h2, 1, dtype=dtype)
        with torch.no_grad():
            for p in self.parameters():
                p.zero_()

    def _gauss(self, a: Tensor) -> Tensor:
        return torch.exp(-(a * a) / (2.0 * self.sigma * self.sigma))

    def forward(self, x: Tensor) -> Tensor:
        """x [B, in_features] -> [B, 1], the joint's normalized command."""
        y = self.output(self._gauss(self.hidden2(self._gauss(self.hidden1(x)))))
        return 2.0 * self._gauss(y) - 1.0 if self.output_neuron == "gaussian" else y


class ArmNetworks(nn.Module):
    """One JointNet per joint; inputs (r/V_m, phi/180), outputs every joint's command / gamma_m.

    ``rng`` given: weights U(-init_range, init_range) in the documented order
    (identical to ``NetworkState.init(rng, joints, spec)``); ``rng=None``:
    all zeros, to be filled by ``load_state_dict`` or ``from_arrays``.
    """

    def __init__(
        self,
        joints: int,
        spec: MlpNetworkSpec | None = None,
        rng: np.random.Generator | None = None,
        dtype=torch.float64,
    ):
        super().__init__()
        spec = spec if spec is not None else MlpNetworkSpec()
        self.joints = int(joints)
        self.hidden = tuple(int(h) for h in spec.hidden)
        self.sigma = float(spec.sigma)
        self.structure = spec.structure
        self.pose_inputs = bool(spec.pose_inputs)
        self.output_neuron = spec.output
        widths = joint_inputs(self.joints, self.structure, base_width(self.joints, spec))
        self.nets = nn.ModuleList(JointNet(int(w), self.hidden, self.sigma, dtype, spec.output) for w in widths)
        state = NetworkState.init(rng, joints, spec) if rng is not None else NetworkState.zeros(joints, spec)
        self.load_arrays(state.params)

    @classmethod
    def from_state(cls, state: NetworkState, dtype=torch.float64) -> ArmNetworks:
        spec = MlpNetworkSpec(
            hidden=state.hidden,
            sigma=state.sigma,
            structure=state.structure,
            pose_inputs=state.base != 2,
            output=state.output,
        )
        nets = cls(state.joints, spec, dtype=dtype)
        nets.load_arrays(state.params)
        return nets

    def _state_layout(self) -> NetworkState:
        spec = MlpNetworkSpec(
            hidden=self.hidden,
            sigma=self.sigma,
            structure=self.structure,
            pose_inputs=self.pose_inputs,
            output=self.output_neuron,
        )
        return NetworkState.zeros(self.joints, spec)

    def load_arrays(self, params: np.ndarray) -> None:
        """Copy a flat parameter vector (NetworkState layout) into the modules, exactly."""
        layout = self._state_layout()
        layout.params[:] = params  # shape checked here
        with torch.no_grad():
            for k, net in enumerate(self.nets):
                W1, b1, W2, b2, W3, b3 = layout.layers(k)
                for param, value in zip(_params(net), (W1, b1, W2, b2, W3, b3)):
                    param.copy_(torch.from_numpy(np.ascontiguousarray(value)))

    def forward(self, x: Tensor) -> Tensor:
        """x [B, 2] -> [B, joints]; in the dependent structure joint k is fed the outputs of joints 0..k-1."""
        outs: list[Tensor] = []
        for net in self.nets:
            inp = torch.cat([x, *outs], dim=1) if self.structure == "dependent" and outs else x
            outs.append(net(inp))
        return torch.cat(outs, dim=1)

    def forward_teacher(self, x: Tensor, upstream: Tensor) -> Tensor:
        """Like forward, but joint k is fed the given commands ``upstream[:, :k]`` (e.g. HAEA's)."""
        outs = []
        for k, net in enumerate(self.nets):
            inp = torch.cat([x, upstream[:, :k]], dim=1) if self.structure == "dependent" else x
            outs.append(net(inp))
        return torch.cat(outs, dim=1)


def _params(net: JointNet) -> tuple[Tensor, ...]:
    """A joint net's parameters in layout order: W1, b1, W2, b2, W3, b3."""
    return (
        net.hidden1.weight,
        net.hidden1.bias,
        net.hidden2.weight,
        net.hidden2.bias,
        net.output.weight,
        net.output.bias,
    )


def to_arrays(nets: ArmNetworks) -> np.ndarray:
    """The flat float64 parameter vector (NetworkState layout) of ``nets``; exact for float64 modules."""
    parts = [p.detach().cpu().to(torch.float64).reshape(-1).numpy() for net in nets.nets for p in _params(net)]
    return np.ascontiguousarray(np.concatenate(parts))


def from_arrays(params: np.ndarray, joints: int, spec: MlpNetworkSpec, dtype=torch.float64) -> ArmNetworks:
    """ArmNetworks holding the flat parameter vector ``params`` (NetworkState layout)."""
    nets = ArmNetworks(joints, spec, dtype=dtype)
    nets.load_arrays(np.asarray(params, dtype=np.float64))
    return nets


def to_state(nets: ArmNetworks, velocity: np.ndarray | None = None) -> NetworkState:
    """A NetworkState with ``nets``' parameters (momentum buffers: ``velocity`` or zeros)."""
    state = nets._state_layout()
    state.params[:] = to_arrays(nets)
    if velocity is not None:
        state.velocity[:] = velocity
    return state


def state_dict_bytes(nets: ArmNetworks) -> bytes:
    """``nets.state_dict()`` serialized with torch.save: what the service stores."""
    buffer = io.BytesIO()
    torch.save(nets.state_dict(), buffer)
    return buffer.getvalue()


def load_state_dict_bytes(data: bytes, joints: int, spec: MlpNetworkSpec) -> ArmNetworks:
    """Rebuild ArmNetworks from ``state_dict_bytes`` output (weights_only: no code runs on load)."""
    state_dict = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    dtype = next(iter(state_dict.values())).dtype if state_dict else torch.float64
    nets = ArmNetworks(joints, spec, dtype=dtype)
    nets.load_state_dict(state_dict)  # strict: a wrong architecture is an error
    return nets
