"""The source library's options (MODEL.md section 3; ``MlpNetworkSpec``): Nguyen-Widrow initial weights, a Gaussian
output neuron, the momentum memory's jumps and the ``neuroph-2.5`` preset, each against an independent reference:
a norm computed here, a first update worked out here by hand, torch's autograd."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionlearn.learning import nn as bp
from motionlearn.study.experiment import plan
from motionlearn.core.spec import ExperimentSpec, MlpNetworkSpec, RunConfig
from motionlearn.core.paths import SpecError, apply_overrides
from motionlearn.core.digest import config_digest as _config_digest
from motionlearn.learning.training import run_training

from tests.learning.test_backprop import fresh, smooth_set

PATHS = ["auto", "generic", "scalar"]


# ------------------------------------------------------------------ Nguyen-Widrow


def test_nguyen_widrow_rescales_every_layer_to_one_norm():
    """Every layer's weights and biases together (the output layer's too) have the Euclidean norm
    0.7 * h^(1/n), h = (4 + 1) + (5 + 1) = 11 hidden neurons and n = n_in + 1 inputs, bias neurons counted; each
    layer is the U(-0.7, 0.7) draw scaled by one factor."""
    spec = MlpNetworkSpec(hidden=(4, 5), structure="dependent", init_rule="nguyen-widrow")
    state = fresh(spec, seed=7)
    draw = np.random.default_rng(7).uniform(-0.7, 0.7, state.params.size)  # the same one call, in layout order
    # 0.7 * 11 ** (1/3), 0.7 * 11 ** (1/4), 0.7 * 11 ** (1/5): joints 0, 1, 2 have 2, 3, 4 inputs
    betas = [1.5567860634, 1.2748122008, 1.1307759863]
    for k, beta in enumerate(betas):
        o = int(state.offsets[k])
        n_in = 2 + k
        layer_sizes = [4 * n_in + 4, 5 * 4 + 5, 5 + 1]  # [W1 | b1], [W2 | b2], [W3 | b3] in layout order
        for size in layer_sizes:
            got, raw = state.params[o : o + size], draw[o : o + size]
            norm = math.sqrt(sum(float(w) ** 2 for w in got))
            assert norm == pytest.approx(beta, rel=1e-9)
            scale = got / raw
            assert np.allclose(scale, scale[0], rtol=1e-13) and scale[0] > 0
            o += size
        assert o == int(state.offsets[k + 1])
    assert bp.nguyen_widrow_beta(2, 4, 5) == pytest.approx(betas[0], rel=1e-10)
    # not one neuron's vector: the rows of a layer have different norms (Nguyen-Widrow's paper would make them equal)
    W1, b1, *_ = state.layers(0)
    rows = np.sqrt((W1 * W1).sum(axis=1) + b1 * b1)
    assert rows.max() - rows.min() > 0.05
    # the rule draws with the uniform rule's stream: init_range is not read
    other = fresh(
        MlpNetworkSpec(hidden=(4, 5), structure="dependent", init_rule="nguyen-widrow", init_range=0.2), seed=7
    )
    np.testing.assert_allclose(other.params, state.params, rtol=1e-13)


# ------------------------------------------------------------------ the first update, by hand


def _g(a: float, sigma: float) -> float:
    return math.exp(-a * a / (2 * sigma * sigma))


def hand_update(
    w: list[float],
    x: tuple[float, float],
    q: float,
    lr: float,
    sigma: float,
    *,
    gaussian: bool = False,
    momentum: float = 0.0,
    previous: list[float] | None = None,
) -> tuple[list[float], list[float]]:
    """One textbook update of a [2 -> 1 -> 1 -> 1] net, w = [w11, w12, b1, w2, b2, w3, b3] (the state's layout),
    on one pattern of normalized command q: (the new weights, the weight changes)."""
    w11, w12, b1, w2, b2, w3, b3 = w
    a1 = b1 + w11 * x[0] + w12 * x[1]
    z1 = _g(a1, sigma)
    a2 = b2 + w2 * z1
    z2 = _g(a2, sigma)
    a3 = b3 + w3 * z2
    if gaussian:  # target (q + 1) / 2, y = g(a3), delta = err * g'(a3)
        y = _g(a3, sigma)
        d3 = ((q + 1) / 2 - y) * (-a3 / sigma**2) * y
    else:
        d3 = q - a3
    d2 = (-a2 / sigma**2) * z2 * w3 * d3
    d1 = (-a1 / sigma**2) * z1 * w2 * d2
    grad = [d1 * x[0], d1 * x[1], d1, d2 * z1, d2, d3 * z2, d3]
    previous = previous or [0.0] * 7
    dw = [lr * g + momentum * p for g, p in zip(grad, previous)]
    return [a + b for a, b in zip(w, dw)], dw


W0 = [0.3, -0.2, 0.1, 0.4, -0.3, 0.5, 0.2]
X0, Q0, LR, SIGMA = (0.6, -0.4), 0.5, 0.1, 0.5


def tiny(spec: MlpNetworkSpec) -> bp.NetworkState:
    state = bp.NetworkState.zeros(1, spec)
    state.params[:] = W0
    return state


def _one(state, spec, kernel="auto", q=Q0):
    return bp.train(state, np.array([X0]), None, np.array([[q]]), spec, kernel=kernel)


@pytest.mark.parametrize("kernel", ["scalar", "reference"])
@pytest.mark.parametrize("output", ["linear", "gaussian"])
def test_one_update_of_a_tiny_network_by_hand(output, kernel):
    spec = MlpNetworkSpec(hidden=(1, 1), learning_rate=LR, sigma=SIGMA, max_iterations=1, output=output)
    state = tiny(spec)
    report = (
        bp.train_reference(state, np.array([X0]), None, np.array([[Q0]]), spec)
        if kernel == "reference"
        else _one(state, spec, kernel)
    )
    want, _ = hand_update(W0, X0, Q0, LR, SIGMA, gaussian=output == "gaussian")
    np.testing.assert_allclose(state.params, want, rtol=0, atol=1e-15)
    # the epoch error is the output neuron's, in its own units: (0.75 - y)^2 / 2 for the Gaussian one
    y = bp.forward_reference(tiny(spec).layers(0), np.array(X0), SIGMA, output)[4]
    t = (Q0 + 1) / 2 if output == "gaussian" else Q0
    assert report.error[0] == pytest.approx(0.5 * (t - y) ** 2, rel=1e-13)
    assert (
        (0 < y < 1)
        if output == "gaussian"
        else y == pytest.approx(0.2 + 0.5 * _g(-0.3 + 0.4 * _g(0.1 + 0.26, SIGMA), SIGMA))
    )
    # predict maps the Gaussian neuron back to a command: 2 y - 1
    after = bp.forward_reference(state.layers(0), np.array(X0), SIGMA, output)[4]
    command = 2 * after - 1 if output == "gaussian" else after
    assert bp.predict(state, np.array([X0]))[0, 0] == pytest.approx(command, abs=1e-15)
    assert bp.predict_reference(state, np.array([X0]))[0, 0] == pytest.approx(command, abs=1e-15)


@pytest.mark.parametrize("kernel", PATHS)
def test_the_first_update_jump_adds_a_quarter_of_each_weight_once(kernel):
    """Neuroph 2.5 remembers the previous weight, starting at 0: the first update is lr delta x + 0.25 (w - 0); the
    second carries the first's change (no new jump). 2.6/2.7 ("jump-every-call") jump again at the next call."""
    base = dict(hidden=(1, 1), learning_rate=LR, sigma=SIGMA, max_iterations=1, momentum=0.25)
    for memory in ("zero", "first-update-jump", "jump-every-call"):
        spec = MlpNetworkSpec(**base, momentum_memory=memory)
        state = tiny(spec)
        if memory == "first-update-jump":  # what NetworkState.init does when it draws the weights (asserted)
            state.velocity[:] = state.params
            drawn = fresh(spec, joints=1)
            assert drawn.velocity.any() and np.array_equal(drawn.velocity, drawn.params)
        previous = list(W0) if memory != "zero" else None
        want, dw = hand_update(W0, X0, Q0, LR, SIGMA, momentum=0.25, previous=previous)
        _one(state, spec, kernel)
        np.testing.assert_allclose(state.params, want, rtol=0, atol=1e-15)
        if memory != "zero":  # the jump itself: 1.25 w + lr delta x
            plain, _ = hand_update(W0, X0, Q0, LR, SIGMA)
            np.testing.assert_allclose(state.params, [1.25 * w + (p - w) for w, p in zip(W0, plain)], atol=1e-15)
        # the second call: the memory holds the first change, or (every call) the current weights again
        want2, _ = hand_update(
            want, X0, -0.2, LR, SIGMA, momentum=0.25, previous=want if memory == "jump-every-call" else dw
        )
        _one(state, spec, kernel, q=-0.2)
        np.testing.assert_allclose(state.params, want2, rtol=0, atol=1e-14)
    # read only with momentum: at 0 every memory is plain back-propagation
    plain = tiny(MlpNetworkSpec(hidden=(1, 1)))
    jump = MlpNetworkSpec(
        hidden=(1, 1), learning_rate=LR, sigma=SIGMA, max_iterations=1, momentum_memory="jump-every-call"
    )
    _one(plain, jump, kernel)
    np.testing.assert_allclose(plain.params, hand_update(W0, X0, Q0, LR, SIGMA)[0], atol=1e-15)
    assert not fresh(MlpNetworkSpec(momentum_memory="first-update-jump")).velocity.any()


# ------------------------------------------------------------------ the Gaussian output neuron against autograd


def test_gaussian_output_update_equals_torch_autograd():
    """Two joints (lanes), hidden (4, 4), one pattern, one textbook epoch: w - lr * d/dw 0.5 (t - g(a3))^2, with
    t = (q + 1) / 2, as torch differentiates it."""
    spec = MlpNetworkSpec(hidden=(4, 4), learning_rate=0.3, max_iterations=1, output="gaussian")
    state = fresh(spec, joints=2, seed=3)
    before = state.copy()
    inputs, targets = np.array([[0.7, -0.3]]), np.array([[0.4, -0.6]])
    bp.train(state, inputs, None, targets, spec)
    for k in range(2):
        params = [torch.tensor(np.array(a), dtype=torch.float64, requires_grad=True) for a in before.layers(k)]
        W1, b1, W2, b2, W3, b3 = params

        def g(a):
            return torch.exp(-a * a / (2 * 0.5**2))

        y = g(W3 @ g(W2 @ g(W1 @ torch.tensor(inputs[0]) + b1) + b2) + b3)
        loss = 0.5 * ((targets[0, k] + 1) / 2 - y[0]) ** 2
        loss.backward()
        want = np.concatenate([(p - 0.3 * p.grad).detach().numpy().reshape(-1) for p in params])
        np.testing.assert_allclose(state.params[state.offsets[k] : state.offsets[k + 1]], want, rtol=0, atol=1e-15)
        assert np.abs(want - before.params[before.offsets[k] : before.offsets[k + 1]]).max() > 1e-4
    # the torch modules users load compute the same commands
    from motionlearn.learning import networks

    nets = networks.ArmNetworks.from_state(state)
    with torch.no_grad():
        torch_commands = nets(torch.tensor(inputs)).numpy()
    np.testing.assert_allclose(torch_commands, bp.predict(state, inputs), atol=1e-15)


@pytest.mark.parametrize("structure", ["independent", "dependent"])
def test_every_kernel_gives_the_scalar_numbers_with_the_options(structure):
    """Gaussian output and a jump at every call: the lane paths and the engine equal the scalar kernel bit for bit,
    and the numpy reference to rounding; training lowers the error, the commands stay in [-1, 1]."""
    spec = MlpNetworkSpec(
        hidden=(4, 4),
        structure=structure,
        output="gaussian",
        momentum=0.25,
        momentum_memory="jump-every-call",
        init_rule="nguyen-widrow",
        max_iterations=40,
        error_limit=1e-5,
        learning_rate=0.1,
    )
    inputs, targets = smooth_set(8, seed=4)
    upstream = targets if structure == "dependent" else None
    states = {kernel: fresh(spec, seed=5) for kernel in PATHS + ["engine", "reference"]}
    for _call in range(2):
        reports = {kernel: bp.train(states[kernel], inputs, upstream, targets, spec, kernel=kernel) for kernel in PATHS}
        reports["engine"] = bp.TrainingEngine(spec, 3).train_many([(states["engine"], inputs, upstream, targets)])[0]
        reports["reference"] = bp.train_reference(states["reference"], inputs, upstream, targets, spec)
        for kernel in ("auto", "generic", "engine"):
            np.testing.assert_array_equal(states[kernel].params, states["scalar"].params, err_msg=kernel)
            np.testing.assert_array_equal(reports[kernel].epochs, reports["scalar"].epochs)
        np.testing.assert_allclose(states["reference"].params, states["scalar"].params, atol=1e-11)
    first = bp.train(fresh(spec, seed=5), inputs, upstream, targets, spec.model_copy(update={"max_iterations": 1}))
    # (a Gaussian output neuron can start saturated, y ~ 0, and barely move: dependent joint 1 here)
    assert reports["scalar"].error.sum() < 0.5 * first.error.sum()
    assert np.all(np.abs(bp.predict(states["scalar"], inputs, upstream)) <= 1)


# ------------------------------------------------------------------ the preset


def test_the_preset_sets_its_fields_and_an_explicit_field_wins():
    preset = MlpNetworkSpec(preset="neuroph-2.5")
    assert (preset.update_order, preset.momentum, preset.momentum_memory, preset.init_rule, preset.init_range) == (
        "library",
        0.25,
        "first-update-jump",
        "uniform",
        0.5,
    )
    assert MlpNetworkSpec(preset="neuroph-2.5", momentum=0.0).momentum == 0.0  # set beside it: wins
    assert MlpNetworkSpec(preset="neuroph-2.5", update_order="textbook").momentum == 0.25
    # --set / an experiment's set: the preset fills what the same overrides leave, over the config it is applied to
    base = apply_overrides(RunConfig(), {"network.momentum": 0.5})
    cfg = apply_overrides(base, {"network.preset": "neuroph-2.5", "network.update_order": "textbook"})
    assert (cfg.network.momentum, cfg.network.update_order, cfg.network.momentum_memory) == (
        0.25,
        "textbook",
        "first-update-jump",
    )
    assert RunConfig.model_validate(cfg.model_dump(mode="json")) == cfg  # the stored config reads back the same
    spec = ExperimentSpec(
        protocol="nn-independent",
        runs=1,
        set={"network.momentum": 0.0},
        sweep={"network.preset": ["none", "neuroph-2.5"]},
    )
    cells = plan(spec)
    assert [(c.config.network.preset, c.config.network.update_order, c.config.network.momentum) for c in cells] == [
        ("none", "textbook", 0.0),
        ("neuroph-2.5", "library", 0.0),
    ]
    with pytest.raises(SpecError, match="network.preset"):
        apply_overrides(RunConfig(), {"network.preset": "neuroph-2.7"})
    # a JSON network group: the preset fills what the group leaves out; 'none' sets nothing
    group = RunConfig.model_validate({"network": {"preset": "neuroph-2.5", "momentum": 0.1, "hidden": [5, 5]}}).network
    assert (group.momentum, group.update_order, group.init_range, group.hidden) == (0.1, "library", 0.5, (5, 5))
    assert apply_overrides(cfg, {"network.preset": "none"}).network.model_dump(
        exclude={"preset"}
    ) == cfg.network.model_dump(exclude={"preset"})


def test_the_mlp_options_are_no_fields_of_the_rbf_learner():
    """The options are the gaussian-mlp learner's own fields (issue 26: the network group is a union of learners):
    on an rbf config they are an error naming the field; an experiment's ``set`` applies them to its gaussian-mlp
    cells only, so ``--set network.output=gaussian`` runs nn-learners' rbf cells exactly as without it."""
    small = {
        "robot.joints": 2,
        "network.structure": "dependent",
        "training.size": 4,
        "training.test_targets": 5,
        "haea.generations": 6,
        "haea.population": 8,
        "haea.bits": 4,
        "network.learner": "rbf",
    }
    rbf = apply_overrides(RunConfig(), small)
    for field in ("network.output", "network.init_rule", "network.hidden"):
        with pytest.raises(SpecError) as bad:
            apply_overrides(rbf, {field: MlpNetworkSpec.model_fields[field.split(".")[1]].default})
        assert bad.value.path == field and "gaussian-mlp learner" in bad.value.message
    options = {"network.output": "gaussian", "network.init_rule": "nguyen-widrow"}
    plain, with_options = (plan(ExperimentSpec(protocol="nn-learners", runs=1, set=extra)) for extra in ({}, options))
    for a, b in zip(plain, with_options):
        if a.config.network.learner == "rbf":
            assert a.config == b.config  # not applied
        else:
            assert (b.config.network.output, b.config.network.init_rule) == ("gaussian", "nguyen-widrow")
    run = run_training(rbf, np.random.default_rng(3), seeded=False)
    assert run.metrics["TS_Total"] > 1


BEFORE_THE_OPTIONS = {  # _config_digest(cfg, seeded) at commit 6e0de04, before these fields existed
    (False, False): "177ee9d09d996c77753e6b42918074dc904ee6fa5e223cebb1c13a86db4a4489",
    (False, True): "e23f17fa5e9ada99c43584d4735caf54e5b4c3a654b79b6324e2e0a53d9e0583",
    (True, False): "a2e76215e18323be821f4acadd48082ff74e1979ccd6296a998efbe934ad89d8",
    (True, True): "02fc1d24b506502238667cf366ba7b7e3101e8b6150e234dd13acc999811ccf9",
}


@pytest.mark.parametrize("seeded", [False, True])
@pytest.mark.parametrize("momentum", [False, True])
def test_a_checkpoint_written_before_the_options_still_resumes(momentum, seeded):
    """The new fields at their earlier behaviour leave the checkpoint digest as it was; set, they change it."""
    overrides = {"fitness.t_mmax": "joint-limit"}  # explicit: the digests above do not depend on its default
    if momentum:
        overrides |= {"network.momentum": 0.25, "network.update_order": "library", "robot.joints": 2}
    cfg = apply_overrides(RunConfig(), overrides)
    assert _config_digest(cfg, seeded) == BEFORE_THE_OPTIONS[(momentum, seeded)]
    for key, value in (
        ("init_rule", "nguyen-widrow"),
        ("output", "gaussian"),
        ("momentum_memory", "jump-every-call"),
        ("preset", "neuroph-2.5"),
    ):
        digest = _config_digest(apply_overrides(cfg, {f"network.{key}": value}), seeded)
        if key == "momentum_memory" and not momentum:  # no momentum, no memory: not read, the same numbers
            assert digest == BEFORE_THE_OPTIONS[(momentum, seeded)]
        else:
            assert digest != BEFORE_THE_OPTIONS[(momentum, seeded)]
