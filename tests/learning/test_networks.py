"""The torch modules (motionlearn.learning.networks) hold exactly the trainer's networks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from motionlearn.learning import nn as bp
from motionlearn.learning import networks as nw
from motionlearn.core.spec import MlpNetworkSpec

JOINTS = 3


def trained_state(spec: MlpNetworkSpec, seed: int = 1) -> bp.NetworkState:
    """A state moved away from its initialization (so a layout mix-up cannot hide)."""
    rng = np.random.default_rng(seed)
    state = bp.NetworkState.init(rng, JOINTS, spec)
    inputs = rng.uniform(-1, 1, (6, 2))
    targets = rng.uniform(-0.5, 0.5, (6, JOINTS))
    bp.train(state, inputs, targets, targets, spec.model_copy(update={"max_iterations": 5, "learning_rate": 0.2}))
    return state


def batch(n: int = 9, seed: int = 3):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (n, 2)), rng.uniform(-1, 1, (n, JOINTS))


@pytest.mark.parametrize("structure", ["independent", "dependent"])
@pytest.mark.parametrize("hidden", [(4, 4), (10, 7)])
def test_torch_forward_equals_numpy_predict(structure, hidden):
    spec = MlpNetworkSpec(hidden=hidden, structure=structure)
    state = trained_state(spec)
    nets = nw.from_arrays(state.params, JOINTS, spec)
    x, upstream = batch()
    with torch.no_grad():
        chained = nets(torch.from_numpy(x)).numpy()
        teacher = nets.forward_teacher(torch.from_numpy(x), torch.from_numpy(upstream)).numpy()
    np.testing.assert_allclose(chained, bp.predict(state, x), rtol=0, atol=1e-13)
    np.testing.assert_allclose(teacher, bp.predict(state, x, upstream), rtol=0, atol=1e-13)
    if structure == "dependent":
        assert np.abs(chained[:, 1:] - teacher[:, 1:]).max() > 1e-6
    else:
        np.testing.assert_array_equal(chained, teacher)


@pytest.mark.parametrize("structure", ["independent", "dependent"])
def test_array_conversions_are_exact(structure):
    spec = MlpNetworkSpec(hidden=(5, 6), structure=structure)
    state = trained_state(spec)
    nets = nw.from_arrays(state.params, JOINTS, spec)
    assert all(p.dtype == torch.float64 for p in nets.parameters())
    back = nw.to_arrays(nets)
    assert back.dtype == np.float64 and back.tobytes() == state.params.tobytes()
    again = nw.to_state(nets, state.velocity)
    assert np.array_equal(again.params, state.params) and np.array_equal(again.velocity, state.velocity)
    assert nw.ArmNetworks.from_state(state).state_dict().keys() == nets.state_dict().keys()
    # torch's layout: joint k's first layer is [h1, 2 + k] (dependent), never padded
    widths = [nets.state_dict()[f"nets.{k}.hidden1.weight"].shape for k in range(JOINTS)]
    assert widths == ([(5, 2 + k) for k in range(JOINTS)] if structure == "dependent" else [(5, 2)] * JOINTS)
    assert nets.state_dict()["nets.2.output.weight"].shape == (1, 6)
    np.testing.assert_array_equal(nets.state_dict()["nets.1.hidden2.weight"].numpy(), state.layers(1)[2])


def test_seeded_construction_matches_the_numpy_init_and_leaves_torch_rng_alone():
    spec = MlpNetworkSpec(hidden=(4, 4), structure="dependent")
    torch_rng = torch.random.get_rng_state()
    nets = nw.ArmNetworks(JOINTS, spec, rng=np.random.default_rng(42))
    assert torch.equal(torch_rng, torch.random.get_rng_state())
    assert np.array_equal(nw.to_arrays(nets), bp.NetworkState.init(np.random.default_rng(42), JOINTS, spec).params)
    assert not nw.to_arrays(nw.ArmNetworks(JOINTS, spec)).any()  # no rng: zeros, to be loaded


@pytest.mark.parametrize("structure", ["independent", "dependent"])
def test_state_dict_bytes_round_trip_gives_identical_predictions(structure):
    spec = MlpNetworkSpec(hidden=(6, 5), structure=structure)
    nets = nw.from_arrays(trained_state(spec).params, JOINTS, spec)
    data = nw.state_dict_bytes(nets)
    assert isinstance(data, bytes)
    loaded = nw.load_state_dict_bytes(data, JOINTS, spec)
    x, upstream = batch()
    with torch.no_grad():
        assert torch.equal(loaded(torch.from_numpy(x)), nets(torch.from_numpy(x)))
        assert torch.equal(
            loaded.forward_teacher(torch.from_numpy(x), torch.from_numpy(upstream)),
            nets.forward_teacher(torch.from_numpy(x), torch.from_numpy(upstream)),
        )
    assert nw.to_arrays(loaded).tobytes() == nw.to_arrays(nets).tobytes()
    with pytest.raises(RuntimeError):  # a different architecture does not load silently
        nw.load_state_dict_bytes(data, JOINTS, MlpNetworkSpec(hidden=(6, 6), structure=structure))


def test_dependent_modules_chain_in_joint_order():
    spec = MlpNetworkSpec(hidden=(4, 4), structure="dependent")
    nets = nw.from_arrays(trained_state(spec).params, JOINTS, spec)
    x = torch.from_numpy(batch()[0])
    with torch.no_grad():
        out = nets(x)
        # joint 2 sees exactly joints 0 and 1's outputs
        np.testing.assert_array_equal(nets.nets[2](torch.cat([x, out[:, :2]], dim=1))[:, 0], out[:, 2])
        nets.nets[0].output.bias += 0.1
        moved = nets(x)
    assert torch.allclose(moved[:, 0], out[:, 0] + 0.1)
    assert (moved[:, 1:] - out[:, 1:]).abs().max() > 1e-6
