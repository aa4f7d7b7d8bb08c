"""The training process's variants as objects (issue 26, item 2): each built once from the config by its factory,
so ``training.TrainingProcess`` calls their methods instead of branching on the config's fields.

- ``Learner`` (``make_learner``: ``network.learner``): the source's Gaussian MLPs, trained by ``nn.train`` (or
  the ``train_fn`` that replaces it), or section 7's RBF networks (``nn.rbf``), fitted to the whole set.
- ``GrowthRule`` (``make_growth_rule``: ``training.grow``): fixed hidden layers, or one more neuron after
  ``grow_after`` failed samples in a row.
- ``StopRule`` (``make_stop_rule``: ``training.stop``): TS_size new targets, or no new target once the seeded
  loop's threshold has converged.

The sensors (``motionlearn.arm.sensors.Sensors``), the start poses (``motionlearn.learning.poses.Poses``) and the
teacher (``motionlearn.search.coherence.make_teacher``) are the other policies the loop receives. Each policy
draws exactly what the branch it replaces drew, in the same order, so every number is the same.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol

import numpy as np

from motionlearn.core.spec import MlpNetworkSpec, RbfNetworkSpec, RunConfig
from motionlearn.learning import nn
from motionlearn.learning.nn import NetworkState
from motionlearn.learning.nn.rbf import RbfState, load_rbf_bytes, rbf_train
from motionlearn.learning import torch_format

__all__ = [
    "FixedStop",
    "GrowOnFailures",
    "GrowthRule",
    "Learner",
    "MlpLearner",
    "NoGrowth",
    "RbfLearner",
    "StopRule",
    "ThresholdConverged",
    "make_growth_rule",
    "make_learner",
    "make_stop_rule",
    "threshold_converged",
]

TrainFn = Callable[..., nn.TrainReport]


def threshold_converged(history: list[float], window: int, tolerance: float) -> bool:
    """MODEL.md section 7's stopping rule: over the last ``window`` processed targets, the threshold's range
    (max - min) is at most ``tolerance`` times its mean (a threshold at 0 throughout has converged too).
    Fewer targets than ``window`` processed: not yet."""
    if len(history) < window:
        return False
    last = np.asarray(history[-window:], dtype=np.float64)
    return bool(last.max() - last.min() <= tolerance * abs(float(last.mean())))


# ------------------------------------------------------------------ growth


class GrowthRule(Protocol):
    def after_sample(self, state: Any, record: dict[str, Any], counters: Any, init: np.random.Generator) -> Any:
        """The networks after a processed sample (its ``record`` has the outcome); may note ``grown_to``."""

    def weights_spec(self, loaded: Any, spec: MlpNetworkSpec) -> MlpNetworkSpec:
        """The network spec of a run's stored weights (``torch_format.load_state_dict``) for a run with ``spec``."""

    def metrics(self, counters: Any, state: Any) -> dict[str, Any]:
        """What the run's metrics add."""


class NoGrowth:
    """``training.grow = "off"``: the hidden layers stay ``network.hidden`` (the source)."""

    def after_sample(self, state: Any, record: dict[str, Any], counters: Any, init: np.random.Generator) -> Any:
        return state

    def weights_spec(self, loaded: Any, spec: MlpNetworkSpec) -> MlpNetworkSpec:
        return spec

    def metrics(self, counters: Any, state: Any) -> dict[str, Any]:
        return {}


class GrowOnFailures:
    """``training.grow = "failures"`` (MODEL.md section 7): after ``after`` failed samples in a row, one more neuron
    in each hidden layer (``NetworkState.grown``, drawn from the ``init`` stream, which nothing else reads after
    the start), up to ``most`` neurons."""

    def __init__(self, after: int, most: int, init_range: float):
        self.after, self.most, self.init_range = int(after), int(most), init_range

    def after_sample(self, state: Any, record: dict[str, Any], counters: Any, init: np.random.Generator) -> Any:
        c = counters
        c.failing = 0 if record["outcome"] == "accepted" else c.failing + 1
        if c.failing >= self.after and max(state.hidden) < self.most:
            state = state.grown(init, self.init_range)
            c.grown += 1
            c.failing = 0
            record["grown_to"] = list(state.hidden)
        return state

    def weights_spec(self, loaded: Any, spec: MlpNetworkSpec) -> MlpNetworkSpec:
        grown = torch_format.hidden_of(loaded)  # grown networks: their own sizes (strict everywhere else)
        return spec if grown is None else spec.model_copy(update={"hidden": grown})

    def metrics(self, counters: Any, state: Any) -> dict[str, Any]:
        return {"grown": counters.grown, "hidden_final": state.hidden[0]}


def make_growth_rule(cfg: RunConfig) -> GrowthRule:
    t = cfg.training
    if t.grow == "off":
        return NoGrowth()
    if not isinstance(cfg.network, MlpNetworkSpec):  # RunConfig refuses it; said again for the type checker
        raise ValueError("training.grow: the rbf learner has no hidden layers to grow")
    return GrowOnFailures(t.grow_after, t.grow_max, cfg.network.init_range)


# ------------------------------------------------------------------ stopping


class StopRule(Protocol):
    def check(self, seeded: bool) -> None:
        """Raise when the loop (plain or seeded) cannot use the rule."""

    def stops(self, thresholds: list[float]) -> bool:
        """Whether no further new target is drawn, given the seeded loop's thresholds so far."""

    def metrics(self, stopped_at: int | None) -> dict[str, Any]:
        """What the run's metrics add."""


class FixedStop:
    """``training.stop = "fixed"``: TS_size new targets (the source); the faithful metrics stay what they were."""

    name = "fixed"

    def check(self, seeded: bool) -> None:
        return None

    def stops(self, thresholds: list[float]) -> bool:
        return False

    def metrics(self, stopped_at: int | None) -> dict[str, Any]:
        return {}


class ThresholdConverged:
    """``training.stop = "threshold-converged"`` (MODEL.md section 7, seeded loop only)."""

    name = "threshold-converged"

    def __init__(self, window: int, tolerance: float):
        self.window, self.tolerance = window, tolerance

    def check(self, seeded: bool) -> None:
        if not seeded:
            raise ValueError(
                f"training.stop = {self.name!r} reads the threshold T_H of the seeded loop "
                "(nn-seeded, nn-adaptive); this loop has none: use 'fixed'"
            )

    def stops(self, thresholds: list[float]) -> bool:
        return threshold_converged(thresholds, self.window, self.tolerance)

    def metrics(self, stopped_at: int | None) -> dict[str, Any]:
        return {"stopped_early": float(stopped_at is not None)}


def make_stop_rule(cfg: RunConfig) -> StopRule:
    t = cfg.training
    if t.stop == "fixed":
        return FixedStop()
    if t.stop == "threshold-converged":
        return ThresholdConverged(t.stop_window, t.stop_tolerance)
    raise ValueError(f"training.stop: unknown rule {t.stop!r}")


# ------------------------------------------------------------------ learners


class Learner(Protocol):
    def initial(self, init: np.random.Generator, joints: int) -> Any:
        """The untrained networks (their initial weights drawn from ``init``)."""

    def train(self, state: Any, inputs: np.ndarray, commands: np.ndarray, train_fn: TrainFn | None) -> nn.TrainReport:
        """Train ``state`` in place on the set (``commands`` normalized [m, N]); its report."""

    def checkpoint(self, state: Any) -> tuple[list[int] | None, np.ndarray, np.ndarray]:
        """(hidden sizes, params, velocity) a checkpoint stores."""

    def restore(
        self, hidden: list[int] | None, arrays: dict[str, np.ndarray], inputs: np.ndarray, commands: np.ndarray
    ) -> Any:
        """The networks a checkpoint stored (``arrays``: its params and velocity; ``inputs``, ``commands``: the set)."""

    def load(self, data: bytes, growth: GrowthRule) -> Any:
        """The networks of a run's ``weights`` artifact."""


class MlpLearner:
    """``network.learner = "gaussian-mlp"``: the source's networks (MODEL.md section 3), trained by ``nn.train``."""

    def __init__(self, joints: int, spec: MlpNetworkSpec):
        self.joints, self.spec = joints, spec

    def initial(self, init: np.random.Generator, joints: int) -> Any:
        return NetworkState.init(init, joints, self.spec)

    def spec_of(self, state: NetworkState) -> MlpNetworkSpec:
        """The config's network spec, with the hidden sizes ``state`` has grown to."""
        spec = self.spec
        return spec if tuple(spec.hidden) == state.hidden else spec.model_copy(update={"hidden": state.hidden})

    def train(self, state: Any, inputs: np.ndarray, commands: np.ndarray, train_fn: TrainFn | None) -> nn.TrainReport:
        train = train_fn or nn.train
        return train(state, inputs, commands, commands, self.spec_of(state))

    def checkpoint(self, state: Any) -> tuple[list[int] | None, np.ndarray, np.ndarray]:
        return list(state.hidden), state.params, state.velocity

    def restore(
        self, hidden: list[int] | None, arrays: dict[str, np.ndarray], inputs: np.ndarray, commands: np.ndarray
    ) -> Any:
        spec = self.spec
        if hidden and tuple(hidden) != tuple(spec.hidden):  # grown (training.grow)
            spec = spec.model_copy(update={"hidden": tuple(hidden)})
        state = NetworkState.zeros(self.joints, spec)
        state.params[:] = arrays["params"]
        state.velocity[:] = arrays["velocity"]
        return state

    def load(self, data: bytes, growth: GrowthRule) -> Any:
        # read without torch (learning/torch_format.py): a level2-learned run reads its networks back, in
        # its Ray worker or pool process
        loaded = torch_format.load_state_dict(data)  # read once: the growth rule's sizes come from it too
        return torch_format.arm_state(loaded, self.joints, growth.weights_spec(loaded, self.spec))


class RbfLearner:
    """``network.learner = "rbf"`` (MODEL.md section 7, nn-learners): one RBF network per joint, fitted to the whole
    set at each call (``nn.rbf``); ``train_fn`` is not read."""

    def __init__(self, joints: int, spec: RbfNetworkSpec):
        self.joints, self.spec = joints, spec

    def initial(self, init: np.random.Generator, joints: int) -> Any:
        # the draws of a default gaussian-mlp of this structure, all the same: T_H (drawn next from the init stream)
        # is then an MLP run's at the default network.hidden (common numbers)
        shadow = MlpNetworkSpec.model_validate({"structure": self.spec.structure, "pose_inputs": self.spec.pose_inputs})
        NetworkState.init(init, joints, shadow)
        return RbfState.empty(joints, self.spec)

    def train(self, state: Any, inputs: np.ndarray, commands: np.ndarray, train_fn: TrainFn | None) -> nn.TrainReport:
        return rbf_train(state, inputs, commands, commands, self.spec)

    def checkpoint(self, state: Any) -> tuple[list[int] | None, np.ndarray, np.ndarray]:
        return None, np.zeros(0), np.zeros(0)  # a function of the training set: refitted from it

    def restore(
        self, hidden: list[int] | None, arrays: dict[str, np.ndarray], inputs: np.ndarray, commands: np.ndarray
    ) -> Any:
        state = RbfState.empty(self.joints, self.spec)  # fitted again, to the same numbers
        rbf_train(state, inputs, commands, commands, self.spec)
        return state

    def load(self, data: bytes, growth: GrowthRule) -> Any:
        return load_rbf_bytes(data, self.joints, self.spec)


def make_learner(cfg: RunConfig) -> Learner:
    """The learner of ``network.learner``: its variant of the network group holds its own fields."""
    net = cfg.network
    if isinstance(net, RbfNetworkSpec):
        return RbfLearner(cfg.robot.joints, net)
    return MlpLearner(cfg.robot.joints, net)
