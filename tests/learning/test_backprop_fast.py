"""The lane kernels of the faithful trainer, on the x86 path and the forced generic path:
float64 = the scalar kernel bit for bit; the precision options (float32, fused multiply-adds)
within stated tolerances of float64."""

from __future__ import annotations

import inspect
import platform
import typing

import numpy as np
import pytest

from motionlearn.learning import nn as bp
from motionlearn.core.spec import MlpNetworkSpec

from tests.learning.test_backprop import fresh, smooth_set


def with_precision(spec: MlpNetworkSpec, precision: str) -> MlpNetworkSpec:
    """The spec with a precision (model_copy: also an invalid one, to test the trainer's own check)."""
    return spec.model_copy(update={"precision": precision})


def _targets(n: int, joints: int, seed: int = 2):
    inputs, targets = smooth_set(n, seed=seed)
    extra = 0.6 * targets[:, :2] * np.array([1.0, -1.0])  # joints 4, 5: more smooth commands
    return inputs, np.column_stack([targets, extra])[:, :joints]


def _train(kernel: str, state, inputs, upstream, targets, spec):
    return bp.train(state, inputs, upstream, targets, spec, kernel=kernel)


# "auto" is the x86 path on x86 (4 lanes) and the generic one elsewhere; "generic" forces the
# target-independent kernels (2 lanes, no x86 code) on any CPU
LANE_PATHS = ["auto", "generic"]


# ------------------------------------------------ float64: bit for bit

SIMD_CONFIGS = [
    dict(hidden=(4, 4)),  # a specialized size
    dict(hidden=(5, 3), momentum=0.25),  # a generic size, padded lanes in both layers
    dict(hidden=(4, 4), update_order="library", error_measure="after-epoch"),
    dict(hidden=(10, 10), structure="dependent", momentum=0.5, update_order="library"),
    dict(hidden=(5, 3), structure="dependent", error_measure="after-epoch"),
]


@pytest.mark.parametrize("path", LANE_PATHS)
@pytest.mark.parametrize("joints", [1, 2, 3, 5])
@pytest.mark.parametrize("config", SIMD_CONFIGS, ids=lambda c: "-".join(map(str, c.values())))
def test_simd_kernels_equal_the_scalar_kernel_bit_for_bit(config, joints, path):
    """Joints in lanes (stopping at different epochs, lanes refilled with the waiting joints when
    there are more joints than lanes), one joint alone, two calls in a row."""
    spec = MlpNetworkSpec(max_iterations=30, error_limit=2e-3, learning_rate=0.1, **config)
    inputs, targets = _targets(8, joints)
    upstream = np.random.default_rng(9).uniform(-1, 1, targets.shape)
    simd, scalar = fresh(spec, joints=joints, seed=11), fresh(spec, joints=joints, seed=11)
    stops = set()
    for _call in range(2):
        got = _train(path, simd, inputs, upstream, targets, spec)
        want = _train("scalar", scalar, inputs, upstream, targets, spec)
        for name in ("epochs", "error", "converged"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
        np.testing.assert_array_equal(simd.params, scalar.params)
        np.testing.assert_array_equal(simd.velocity, scalar.velocity)
        stops.update(got.epochs.tolist())
    assert np.abs(simd.params - fresh(spec, joints=joints, seed=11).params).max() > 1e-3
    if joints >= 3:
        assert len(stops) > 1  # joints stopped at different epochs: lanes left the lockstep


@pytest.mark.parametrize("path", LANE_PATHS)
def test_simd_kernel_on_a_longer_training_and_an_empty_set(path):
    spec = MlpNetworkSpec(hidden=(8, 8), max_iterations=3000)  # faithful defaults otherwise
    inputs, targets = _targets(20, 4, seed=5)
    simd, scalar = fresh(spec, joints=4), fresh(spec, joints=4)
    got = _train(path, simd, inputs, None, targets, spec)
    want = _train("scalar", scalar, inputs, None, targets, spec)
    np.testing.assert_array_equal(got.epochs, want.epochs)
    np.testing.assert_array_equal(simd.params, scalar.params)
    assert got.converged.any() and len(set(got.epochs.tolist())) > 1
    empty = _train(path, simd, np.zeros((0, 2)), None, np.zeros((0, 4)), spec)
    assert (empty.epochs == 0).all() and empty.converged.all()
    np.testing.assert_array_equal(simd.params, scalar.params)


def test_default_is_this_cpus_lane_path_in_float64():
    assert inspect.signature(bp.train).parameters["kernel"].default == "auto"
    assert bp.kernel_path("auto").name == ("x86" if platform.machine().lower() in ("x86_64", "amd64") else "generic")
    assert bp.kernel_path("generic").lanes(np.float64) == 2 and bp.kernel_path("scalar").lanes(np.float32) == 1
    with pytest.raises(ValueError, match="kernel"):
        bp.kernel_path("simd")
    assert MlpNetworkSpec().precision == "float64"
    assert typing.get_args(MlpNetworkSpec.model_fields["precision"].annotation) == bp.PRECISIONS
    assert bp.precision_of(MlpNetworkSpec()) == (np.float64, False)
    spec = MlpNetworkSpec(hidden=(4, 4))
    inputs, targets = _targets(3, 3)
    with pytest.raises(ValueError, match="precision"):
        bp.train(fresh(spec), inputs, None, targets, with_precision(spec, "float16"))


def test_simd_exponential():
    rng = np.random.default_rng(0)
    x = -np.concatenate([np.linspace(0, 50, 4001), rng.exponential(5.0, 4000), [0.0, 700.0, 708.5, 800.0, np.inf]])
    assert np.array_equal(bp.vector_exp_nonpositive(x), bp.exp_nonpositive(x))  # float64: the scalar kernel's bits
    x32 = x.astype(np.float32)
    got = bp.vector_exp_nonpositive(x32)
    want = np.exp(x32.astype(np.float64)).astype(np.float32)
    ok = want > np.finfo(np.float32).tiny  # above -87 (and normal): within 2 float32 ulp
    assert np.all(np.abs(got[ok] - want[ok]) <= 2 * np.spacing(want[ok]))
    assert np.all(got[x32 < -87.0] == 0.0) and got[0] == 1.0


# -------------------------------------------------- the precision options

TOLERANCES = {  # max |w - w_float64| after the epochs of test_options_stay_close_to_float64 (measured x ~10)
    "float64-fma": 1e-12,
    "float32": 5e-4,
    "float32-fma": 5e-4,
}


@pytest.mark.parametrize("precision", list(TOLERANCES))
def test_options_stay_close_to_float64(precision):
    """3000 epochs on a fixed set, every joint: weights and outputs near the float64 ones; float32
    weights are float32 numbers (stored exactly in the float64 state)."""
    base = MlpNetworkSpec(hidden=(8, 8), error_limit=1e-300, max_iterations=3000)
    inputs, targets = _targets(15, 3, seed=0)
    ref, opt = fresh(base), fresh(base)
    bp.train(ref, inputs, None, targets, base)
    report = bp.train(opt, inputs, None, targets, with_precision(base, precision))
    assert (report.epochs == 3000).all()
    diff = np.abs(opt.params - ref.params).max()
    assert diff <= TOLERANCES[precision]
    assert np.abs(bp.predict(opt, inputs) - bp.predict(ref, inputs)).max() <= TOLERANCES[precision] / 10
    if precision.startswith("float32"):
        assert diff > 0 and np.array_equal(opt.params, opt.params.astype(np.float32).astype(np.float64))


@pytest.mark.parametrize("precision", list(TOLERANCES))
def test_options_converge_like_float64_on_a_learnable_set(precision):
    """Faithful defaults (e_NN 1e-4): the same joints converge, epochs within 2 % of float64's."""
    spec = MlpNetworkSpec(hidden=(6, 6), structure="dependent", momentum=0.25)
    inputs, targets = _targets(12, 4, seed=3)
    upstream = targets.copy()
    ref = bp.train(fresh(spec, joints=4), inputs, upstream, targets, spec)
    got = bp.train(fresh(spec, joints=4), inputs, upstream, targets, with_precision(spec, precision))
    assert ref.converged.all() and got.converged.all()
    assert np.all(np.abs(got.epochs - ref.epochs) <= np.maximum(2, 0.02 * ref.epochs))
    assert np.all(got.error < spec.error_limit)


def test_float32_chained_dependent_inputs():
    """dependent_inputs="network" in float32: joints one after the other, fed the trained outputs."""
    spec = MlpNetworkSpec(hidden=(5, 5), structure="dependent", dependent_inputs="network", max_iterations=200)
    inputs, targets = _targets(8, 3)
    ref, opt = fresh(spec), fresh(spec)
    bp.train(ref, inputs, None, targets, spec)
    bp.train(opt, inputs, None, targets, with_precision(spec, "float32"))
    assert np.abs(opt.params - ref.params).max() < 1e-4


# ------------------------------------------- many trainings in lockstep (option)


def _calls(spec: MlpNetworkSpec, count: int, joints: int = 3, seed: int = 0):
    """Independent calls of one architecture: different sets (1..11 patterns, one empty), states."""
    rng = np.random.default_rng(seed)
    calls = []
    for c in range(count):
        n = 0 if c == 3 else int(rng.integers(1, 12))
        inputs, targets = _targets(max(n, 1), joints, seed=c)
        inputs, targets = inputs[:n], targets[:n]
        calls.append((fresh(spec, joints=joints, seed=c), inputs, rng.uniform(-1, 1, targets.shape), targets))
    return calls


ENGINE_CONFIGS = [
    dict(hidden=(4, 4)),
    dict(hidden=(5, 3), momentum=0.25, update_order="library"),
    dict(hidden=(4, 4), structure="dependent", precision="float32"),
    dict(hidden=(4, 4), momentum=0.25, precision="float32-fma"),
    dict(hidden=(4, 4), error_measure="after-epoch"),  # not in the lanes: trained by train() on submit
]


@pytest.mark.parametrize("path", LANE_PATHS)
@pytest.mark.parametrize("config", ENGINE_CONFIGS, ids=lambda c: "-".join(map(str, c.values())))
def test_engine_equals_train_call_by_call(config, path):
    """More jobs than lanes (lanes refilled as jobs stop), each call = train() on it, bit for bit
    (float64: = the scalar kernel; the float32 options: = train() on the same path)."""
    config = dict(config)
    precision = config.pop("precision", "float64")
    spec = with_precision(MlpNetworkSpec(max_iterations=150, error_limit=2e-3, learning_rate=0.1, **config), precision)
    mine, theirs = _calls(spec, 9), _calls(spec, 9)
    engine = bp.TrainingEngine(spec, 3, kernel=path)
    reports = engine.train_many(mine)
    if engine.supported:  # every pattern update of every job is one used lane of one kernel step
        assert engine.steps[1] == sum(int(r.epochs.sum()) * len(i) for r, (_, i, _, _) in zip(reports, theirs))
        assert 0 < engine.lane_use <= 1
    ref_kernel = "scalar" if precision == "float64" else path
    for (state, *_), (ref, inputs, upstream, targets), got in zip(mine, theirs, reports):
        want = bp.train(ref, inputs, upstream, targets, spec, kernel=ref_kernel)
        for name in ("epochs", "error", "converged"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
        np.testing.assert_array_equal(state.params, ref.params)
        np.testing.assert_array_equal(state.velocity, ref.velocity)
    assert len({int(e) for r in reports for e in r.epochs}) > 3


def test_engine_keeps_taking_calls_while_others_train():
    """submit / advance: a call submitted while others are in the lanes; each ticket answered once."""
    spec = MlpNetworkSpec(hidden=(4, 4), max_iterations=400, error_limit=1e-3, learning_rate=0.1)
    mine, theirs = _calls(spec, 40, seed=4), _calls(spec, 40, seed=4)
    engine = bp.TrainingEngine(spec, 3)
    tickets = {engine.submit(*mine[i]): i for i in range(3)}
    answered, next_call, table_sizes = {}, 3, []
    while len(answered) < len(mine):
        for ticket, report in engine.advance():
            assert ticket not in answered
            answered[ticket] = report
            if next_call < len(mine):
                tickets[engine.submit(*mine[next_call])] = next_call
                next_call += 1
                table_sizes.append(engine.job_n.size)
    assert not engine.busy and engine.advance() == []
    assert max(table_sizes) < 3 * len(mine)  # stopped jobs were dropped from the tables on the way
    for ticket, i in tickets.items():
        ref, inputs, upstream, targets = theirs[i]
        want = bp.train(ref, inputs, upstream, targets, spec)
        np.testing.assert_array_equal(answered[ticket].epochs, want.epochs)
        np.testing.assert_array_equal(mine[i][0].params, ref.params)
