"""The faithful trainer (motionlearn.learning.nn): compiled kernel = numpy reference = the stated rule."""

from __future__ import annotations

import numpy as np
import pytest

from motionlearn.learning import nn as bp
from motionlearn.core.spec import MlpNetworkSpec

JOINTS = 3


def smooth_set(n: int, seed: int = 0):
    """n targets: inputs (r/V_m, phi/180) and a smooth known mapping to 3 normalized commands."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.3, 1.0, n)
    phi = rng.uniform(-1.0, 1.0, n)
    inputs = np.column_stack([r, phi])
    targets = np.column_stack([0.5 * np.sin(np.pi * phi / 2) * r, 0.4 * (r - 0.6), 0.3 * np.cos(phi) * r])
    return inputs, targets


def fresh(spec: MlpNetworkSpec, joints: int = JOINTS, seed: int = 1) -> bp.NetworkState:
    return bp.NetworkState.init(np.random.default_rng(seed), joints, spec)


# ------------------------------------------------------------------ layout


def test_init_draws_the_flat_vector_in_layout_order():
    spec = MlpNetworkSpec(hidden=(4, 5), structure="dependent", init_range=0.3)
    state = fresh(spec, seed=7)
    expected = np.random.default_rng(7).uniform(-0.3, 0.3, state.params.size)
    assert np.array_equal(state.params, expected)
    assert np.all(np.abs(state.params) <= 0.3)
    assert not state.velocity.any()
    # joint k of the dependent structure has 2 + k inputs; no padding anywhere
    assert list(state.in_features) == [2, 3, 4]
    assert state.params.size == sum(5 * 1 + 4 * 5 + 5 + 4 + 4 * n_in + 1 for n_in in (2, 3, 4))
    W1, b1, W2, b2, W3, b3 = state.layers(2)
    assert [a.shape for a in (W1, b1, W2, b2, W3, b3)] == [(4, 4), (4,), (5, 4), (5,), (1, 5), (1,)]
    # views in order: joint 2's W1 starts at its offset, b3 is the joint's last value
    assert W1[0, 0] == state.params[state.offsets[2]] and b3[0] == state.params[state.offsets[3] - 1]


def test_state_rejects_a_different_architecture():
    state = fresh(MlpNetworkSpec(hidden=(4, 4)))
    inputs, targets = smooth_set(3)
    with pytest.raises(ValueError, match="hidden"):
        bp.train(state, inputs, None, targets, MlpNetworkSpec(hidden=(4, 5)))
    dep = fresh(MlpNetworkSpec(hidden=(4, 4), structure="dependent"))
    with pytest.raises(ValueError, match="upstream"):
        bp.train(dep, inputs, None, targets, MlpNetworkSpec(hidden=(4, 4), structure="dependent"))


def test_kernel_exponential_within_one_ulp_of_libm():
    x = -np.concatenate([np.linspace(0, 50, 20001), np.random.default_rng(0).exponential(5.0, 20000), [0.0, 700.0]])
    got, want = bp.exp_nonpositive(x), np.exp(x)
    assert got[0] == 1.0
    assert np.all(np.abs(got - want) <= np.spacing(want))
    assert bp.exp_nonpositive(np.array([-708.5, -800.0, -np.inf])).tolist() == [0.0, 0.0, 0.0]
    assert np.isnan(bp.exp_nonpositive(np.array([np.nan]))[0])


# ------------------------------------------------- the rule, independently


def _loss(layers, x, target, sigma):
    return 0.5 * (target - bp.forward_reference(layers, x, sigma)[4]) ** 2


def _fd_gradient(layers, x, target, sigma, h=1e-6):
    """Central finite differences of 0.5 * err^2 with respect to every parameter."""
    grads = []
    for w in layers:
        g = np.zeros_like(w)
        for idx in np.ndindex(w.shape):
            keep = w[idx]
            w[idx] = keep + h
            up = _loss(layers, x, target, sigma)
            w[idx] = keep - h
            down = _loss(layers, x, target, sigma)
            w[idx] = keep
            g[idx] = (up - down) / (2 * h)
        grads.append(g)
    return grads


@pytest.mark.parametrize("joint", [0, 2])
def test_reference_update_is_lr_times_minus_the_gradient_and_momentum_adds_the_previous_step(joint):
    spec = MlpNetworkSpec(hidden=(4, 3), structure="dependent")
    state = fresh(spec, seed=3)
    layers, velocity = state.layers(joint), state.layers(joint, "velocity")
    rng = np.random.default_rng(4)
    lr, momentum, sigma = 0.3, 0.25, state.sigma
    x1, x2 = rng.uniform(-1, 1, 2 + joint), rng.uniform(-1, 1, 2 + joint)

    before = [w.copy() for w in layers]
    grad = _fd_gradient(layers, x1, 0.7, sigma)
    err = bp.reference_step(layers, velocity, x1, 0.7, sigma, lr, momentum)
    assert err == pytest.approx(_loss(before, x1, 0.7, sigma), rel=1e-14)
    step1 = [w - b for w, b in zip(layers, before)]
    for s, g in zip(step1, grad):
        np.testing.assert_allclose(s, -lr * g, rtol=1e-6, atol=1e-11)
    assert max(np.abs(s).max() for s in step1) > 1e-4  # a real step, not a vacuous check

    before = [w.copy() for w in layers]
    grad = _fd_gradient(layers, x2, -0.4, sigma)
    bp.reference_step(layers, velocity, x2, -0.4, sigma, lr, momentum)
    for w, b, g, s1 in zip(layers, before, grad, step1):
        np.testing.assert_allclose(w - b, -lr * g + momentum * s1, rtol=1e-6, atol=1e-11)


def test_library_order_changes_only_the_hidden_deltas():
    """Output layer: same update in both orders; hidden layers: deltas from the updated weights."""
    spec = MlpNetworkSpec(hidden=(5, 4))
    a, b = fresh(spec, seed=5), fresh(spec, seed=5)
    x = np.array([0.8, -0.3])
    la, lb = a.layers(0), b.layers(0)
    bp.reference_step(la, a.layers(0, "velocity"), x, 0.9, a.sigma, 0.5, library=False)
    bp.reference_step(lb, b.layers(0, "velocity"), x, 0.9, b.sigma, 0.5, library=True)
    assert np.array_equal(la[4], lb[4]) and np.array_equal(la[5], lb[5])
    for k in range(4):
        assert np.abs(la[k] - lb[k]).max() > 1e-8


# --------------------------------------------- compiled kernel = reference

CONFIGS = [
    dict(hidden=(4, 4)),
    dict(hidden=(10, 10)),
    dict(hidden=(4, 4), momentum=0.25),
    dict(hidden=(10, 10), momentum=0.25, update_order="library"),
    dict(hidden=(4, 4), update_order="library"),
    dict(hidden=(4, 4), error_measure="after-epoch"),
    dict(hidden=(10, 10), error_measure="after-epoch", momentum=0.5),
    dict(hidden=(4, 4), structure="dependent"),
    dict(hidden=(10, 10), structure="dependent", momentum=0.25, update_order="library"),
    dict(hidden=(4, 4), structure="dependent", error_measure="after-epoch", update_order="library"),
    dict(hidden=(4, 4), structure="dependent", dependent_inputs="network", momentum=0.25),
    dict(hidden=(10, 10), structure="dependent", dependent_inputs="network", error_measure="after-epoch"),
]


def _config_id(c):
    return "-".join(f"{v}" if k != "hidden" else "x".join(map(str, v)) for k, v in c.items())


@pytest.mark.parametrize("limit", [2e-3, 1e-12], ids=["reachable", "fixed-epochs"])
@pytest.mark.parametrize("config", CONFIGS, ids=_config_id)
def test_compiled_trainer_equals_reference(config, limit):
    """Two calls (the second continues, with the momentum state); a limit some joints reach, or none."""
    spec = MlpNetworkSpec(max_iterations=40, error_limit=limit, learning_rate=0.1, **config)
    inputs, targets = smooth_set(8, seed=2)
    upstream = np.random.default_rng(9).uniform(-1, 1, targets.shape)
    fast, slow = fresh(spec, seed=11), fresh(spec, seed=11)
    for _call in range(2):
        got = bp.train(fast, inputs, upstream, targets, spec)
        want = bp.train_reference(slow, inputs, upstream, targets, spec)
        np.testing.assert_array_equal(got.epochs, want.epochs)
        np.testing.assert_array_equal(got.converged, want.converged)
        np.testing.assert_allclose(got.error, want.error, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(fast.params, slow.params, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.velocity, slow.velocity, rtol=0, atol=1e-9)
        if limit < 1e-10:
            assert (got.epochs == 40).all()
    assert np.abs(fast.params - fresh(spec, seed=11).params).max() > 1e-3  # it did train
    np.testing.assert_allclose(bp.predict(fast, inputs), bp.predict_reference(fast, inputs), atol=1e-12)
    np.testing.assert_allclose(
        bp.predict(fast, inputs, upstream), bp.predict_reference(fast, inputs, upstream), atol=1e-12
    )


def test_reference_comparison_covers_both_stop_outcomes():
    """The equality test above sees joints that converge early and joints that exhaust the epochs."""
    spec = MlpNetworkSpec(hidden=(4, 4), max_iterations=40, error_limit=2e-3, learning_rate=0.1)
    inputs, targets = smooth_set(8, seed=2)
    report = bp.train(fresh(spec, seed=11), inputs, None, targets, spec)
    assert report.converged.any() and not report.converged.all()
    assert report.epochs[report.converged].max() < 40 and (report.epochs[~report.converged] == 40).all()


# ----------------------------------------------------------- stop rules


def test_learns_a_smooth_mapping_below_the_error_limit():
    spec = MlpNetworkSpec(hidden=(8, 8))  # faithful defaults: lr 0.02, e_NN 1e-4, I_NN 25000
    inputs, targets = smooth_set(15)
    state = fresh(spec)
    report = bp.train(state, inputs, None, targets, spec)
    assert report.converged.all()
    assert (report.epochs < spec.max_iterations).all() and (report.epochs > 1).all()
    assert (report.error < spec.error_limit).all()
    mse = 0.5 * ((bp.predict(state, inputs) - targets) ** 2).mean(axis=0)
    assert (mse < 2 * spec.error_limit).all()


@pytest.mark.parametrize("measure", ["during-epoch", "after-epoch"])
def test_impossible_set_uses_exactly_max_iterations(measure):
    """Identical inputs with contradictory targets: joint 0 cannot get below 2 * 0.5 * 0.5^2 / 3."""
    spec = MlpNetworkSpec(hidden=(4, 4), max_iterations=3000, error_measure=measure)
    inputs = np.array([[0.5, 0.2], [0.5, 0.2], [0.9, -0.5]])
    targets = np.array([[0.5, 0.0, 0.1], [-0.5, 0.0, 0.1], [0.0, 0.0, 0.1]])
    report = bp.train(fresh(spec), inputs, None, targets, spec)
    assert report.epochs[0] == 3000 and not report.converged[0] and report.error[0] > 0.08
    # the other joints are consistent and stop on their own
    assert report.converged[1:].all() and (report.epochs[1:] < 3000).all()


def test_a_second_call_continues_from_the_current_weights():
    spec = MlpNetworkSpec(hidden=(6, 6), momentum=0.25, error_limit=1e-12, max_iterations=50)
    inputs, targets = smooth_set(10)
    split, whole = fresh(spec), fresh(spec)
    bp.train(split, inputs, None, targets, spec)
    second = bp.train(split, inputs, None, targets, spec)
    bp.train(whole, inputs, None, targets, spec.model_copy(update={"max_iterations": 100}))
    assert (second.epochs == 50).all()
    np.testing.assert_array_equal(split.params, whole.params)  # 50 + 50 epochs, momentum kept
    np.testing.assert_array_equal(split.velocity, whole.velocity)

    converged = MlpNetworkSpec(hidden=(6, 6))
    state = fresh(converged)
    assert bp.train(state, inputs, None, targets, converged).converged.all()
    again = bp.train(state, inputs, None, targets, converged)
    assert (again.epochs == 1).all() and again.converged.all()  # not re-initialized


def test_empty_set_trains_nothing():
    spec = MlpNetworkSpec(hidden=(4, 4))
    state = fresh(spec)
    before = state.params.copy()
    report = bp.train(state, np.zeros((0, 2)), None, np.zeros((0, JOINTS)), spec)
    assert (report.epochs == 0).all() and report.converged.all()
    assert np.array_equal(state.params, before)


# --------------------------------------------------- dependent structure


def _two_upstreams(n: int):
    rng = np.random.default_rng(6)
    upstream = rng.uniform(-1, 1, (n, JOINTS))
    changed = upstream.copy()
    changed[:, 0] += 0.3
    return upstream, changed


@pytest.mark.parametrize("structure", ["independent", "dependent"])
def test_joint_0_feeds_joint_1_only_in_the_dependent_structure(structure):
    spec = MlpNetworkSpec(hidden=(5, 5), structure=structure, max_iterations=20)
    inputs, targets = smooth_set(6)
    upstream, changed = _two_upstreams(6)
    dependent = structure == "dependent"

    state = fresh(spec)
    a, b = bp.predict(state, inputs, upstream), bp.predict(state, inputs, changed)
    assert np.array_equal(a[:, 0], b[:, 0])
    assert (np.abs(a[:, 1] - b[:, 1]).max() > 1e-6) == dependent

    # chained: moving joint 0's output bias moves its outputs, hence joint 1's inputs
    before = bp.predict(state, inputs)
    state.layers(0)[5][0] += 0.2
    after = bp.predict(state, inputs)
    assert np.allclose(after[:, 0] - before[:, 0], 0.2)
    assert (np.abs(after[:, 1] - before[:, 1]).max() > 1e-6) == dependent
    if dependent:  # chaining = feeding joint 0's outputs as upstream
        explicit = np.column_stack([after[:, 0], after[:, 0] * 0, after[:, 0] * 0])
        np.testing.assert_array_equal(bp.predict(state, inputs, explicit)[:, 1], after[:, 1])

    # training on HAEA commands: the upstream command of joint 0 changes joint 1's training
    s1, s2 = fresh(spec), fresh(spec)
    bp.train(s1, inputs, upstream, targets, spec)
    bp.train(s2, inputs, changed, targets, spec)
    joint0, joint1 = slice(s1.offsets[0], s1.offsets[1]), slice(s1.offsets[1], s1.offsets[2])
    assert np.array_equal(s1.params[joint0], s2.params[joint0])
    assert (np.abs(s1.params[joint1] - s2.params[joint1]).max() > 1e-9) == dependent


def test_network_inputs_option_feeds_the_trained_upstream_outputs():
    """dependent_inputs="network": joint 1 trains on joint 0's outputs after joint 0's training."""
    spec = MlpNetworkSpec(hidden=(5, 5), structure="dependent", dependent_inputs="network", max_iterations=30)
    haea = spec.model_copy(update={"dependent_inputs": "haea"})
    inputs, targets = smooth_set(6)
    chained = fresh(spec, joints=2)
    bp.train(chained, inputs, None, targets[:, :2], spec)

    first = fresh(haea, joints=2)
    bp.train(first, inputs, np.zeros((6, 2)), targets[:, :2], haea)
    joint0_outputs = bp.predict(first, inputs)[:, :1]
    manual = fresh(haea, joints=2)
    bp.train(manual, inputs, np.hstack([joint0_outputs, np.zeros((6, 1))]), targets[:, :2], haea)
    np.testing.assert_array_equal(chained.params, manual.params)


# ------------------------------------------------------ torch-batch option


def test_torch_batch_is_an_option_with_the_same_stop_rules():
    assert MlpNetworkSpec().trainer == "faithful"
    spec = MlpNetworkSpec(hidden=(6, 6), trainer="torch-batch", max_iterations=150, error_limit=2e-3)
    inputs, targets = smooth_set(10)
    state = fresh(spec)
    start = 0.5 * ((bp.predict(state, inputs) - targets) ** 2).mean(axis=0)
    report = bp.train(state, inputs, None, targets, spec)
    end = 0.5 * ((bp.predict(state, inputs) - targets) ** 2).mean(axis=0)
    assert (end < start).all()
    assert ((report.epochs < 150) == report.converged).all()
    assert (report.error[report.converged] < 2e-3).all() and (report.error[~report.converged] >= 2e-3).all()
