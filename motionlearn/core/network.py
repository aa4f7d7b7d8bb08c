"""The ``network`` group of a run config: a discriminated union on ``network.learner`` (issue 26), one variant
per learner, each with only its own fields beside the common ones (``NetworkBase``): ``MlpNetworkSpec``, the
source's Gaussian MLPs and their trainer (MODEL.md section 3), and ``RbfNetworkSpec``, the radial-basis-function
networks of section 7. The paths (``network.hidden``, ``network.rbf_width``...) are those of the flat group
before the union. docs/spec.md, "The network group", says how ``--set``, a ``set``, the digest and earlier
checkpoints read it."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Discriminator, Field, Tag, model_validator

from motionlearn.core.frozen import Frozen, PositiveFloat

__all__ = [
    "LEARNER_FIELDS",
    "LEARNER_MODELS",
    "MLP_ONLY",
    "NETWORK_PRESETS",
    "RBF_ONLY",
    "MlpNetworkSpec",
    "NetworkBase",
    "NetworkSpec",
    "RbfNetworkSpec",
    "config_loc",
    "learner_of",
    "legacy_network",
    "other_learner_paths",
]


class NetworkBase(Frozen):
    """The fields every learner reads (``network.learner`` picks the variant: ``MlpNetworkSpec`` or
    ``RbfNetworkSpec``, each with only its own fields besides these)."""

    structure: Literal["independent", "dependent"] = "independent"
    error_limit: PositiveFloat = Field(
        1e-4, description="e_NN: a sample is learned once every joint's error is below it (either learner)"
    )
    pose_inputs: bool = Field(
        False,
        description="MODEL.md section 7 (level 1b from a pose; nn-pose): each joint's network also takes the "
        "start pose, q0_j / gamma_m for every joint j, after (r/V_m, phi/180); needs training.start = 'random'",
    )

    def shared_inputs(self, joints: int) -> int:
        """The inputs every joint's network shares: (r/V_m, phi/180), and the start pose with ``pose_inputs``."""
        return 2 + int(joints) if self.pose_inputs else 2


class MlpNetworkSpec(NetworkBase):
    """``network.learner = "gaussian-mlp"``: the source's networks (MODEL.md section 3), one Gaussian MLP per joint
    trained by online back-propagation, and the trainer's options."""

    learner: Literal["gaussian-mlp"] = Field(
        "gaussian-mlp",
        description="'gaussian-mlp': the source's networks (MODEL.md section 3); 'rbf' (section 7, "
        "nn-learners): a radial-basis-function network per joint, fitted to the whole set each call",
    )
    hidden: tuple[Annotated[int, Field(ge=1, le=256)], Annotated[int, Field(ge=1, le=256)]] = Field(
        (8, 8), description="the two hidden layers' neurons"
    )
    sigma: float = Field(
        0.5,
        ge=1e-3,
        allow_inf_nan=False,
        description="width of the Gaussian activations (at least 0.001: 1 / sigma^2 of 1e-300 is infinite)",
    )
    dependent_inputs: Literal["haea", "network"] = Field(
        "haea", description="[assumption] upstream inputs in training: HAEA commands, or upstream networks' outputs"
    )
    init_range: float = Field(
        0.5, gt=0, le=100, allow_inf_nan=False, description="[assumption] initial weights U(-x, x) (at most 100)"
    )
    learning_rate: float = Field(
        0.02,
        gt=0,
        le=10,
        allow_inf_nan=False,
        description="back-propagation's step (at most 10: from about 1000 the weights diverge to NaN)",
    )
    momentum: float = Field(0.0, ge=0, lt=1, description="[assumption] 0 (plain BP); the library's default was 0.25")
    update_order: Literal["textbook", "library"] = Field(
        "textbook", description="'library': output layer updated before hidden deltas are computed"
    )
    max_iterations: int = Field(25_000, ge=1, le=10_000_000, description="I_NN epochs")
    error_measure: Literal["during-epoch", "after-epoch"] = Field(
        "during-epoch",
        description="[assumption] epoch error = mean of each pattern's error as it is presented (before its update), "
        "or one extra forward pass after the epoch",
    )
    trainer: Literal["faithful", "torch-batch"] = Field(
        "faithful", description="'faithful': compiled online BP; 'torch-batch': full-batch torch option"
    )
    precision: Literal["float64", "float32", "float64-fma", "float32-fma"] = Field(
        "float64",
        description="arithmetic of the faithful trainer: 'float64' is the reference rule; 'float32' (storage and "
        "arithmetic) and '-fma' (fused multiply-adds) are faster options that change the rounding",
    )
    init_rule: Literal["uniform", "nguyen-widrow"] = Field(
        "uniform",
        description="MODEL.md section 3 (the source's library): initial weights 'uniform', "
        "U(-init_range, init_range) (Neuroph 2.4, 2.5), or 'nguyen-widrow' (Neuroph 2.6 on): U(-0.7, 0.7), then "
        "every layer's incoming weights (biases too) rescaled to the one Euclidean norm 0.7 * h^(1/n), h the hidden "
        "neurons, n the inputs, bias neurons counted (init_range is not read)",
    )
    output: Literal["linear", "gaussian"] = Field(
        "linear",
        description="MODEL.md section 3 (the source's library): the output neuron, 'linear' (the source), "
        "commands q / gamma_m in [-1, 1], or 'gaussian' (the library's default network): the hidden layers' "
        "transfer function, trained on the commands scaled to [0, 1], (q / gamma_m + 1) / 2, and read back as "
        "2 y - 1; read by the gaussian-mlp learner only",
    )
    momentum_memory: Literal["zero", "first-update-jump", "jump-every-call"] = Field(
        "zero",
        description="MODEL.md section 3 (the source's library), read with momentum > 0: the momentum "
        "rule's memory of the previous weight change when training starts, 'zero' (plain momentum); "
        "'first-update-jump' (Neuroph 2.5 as MODEL.md describes it: the memory starts at 0, so the "
        "networks' very first update also adds momentum * w once); 'jump-every-call' (2.6, 2.7: that memory "
        "restarts at every training call, adding momentum * w at each)",
    )
    preset: Literal["none", "neuroph-2.5"] = Field(
        "none",
        description="MODEL.md section 3 (the source's library): 'neuroph-2.5' sets update_order = library, "
        "momentum = 0.25, momentum_memory = first-update-jump, init_rule = uniform, init_range = 0.5; a field set "
        "explicitly beside it (the same network group, or the same --set / set and sweep) wins (docs/library-options.md)",
    )

    @property
    def most_epochs(self) -> int:
        """Epochs of one training call at most: I_NN."""
        return self.max_iterations

    @model_validator(mode="before")
    @classmethod
    def _apply_preset(cls, data: Any) -> Any:
        """The preset fills the fields the input leaves out (an explicitly given field wins)."""
        if isinstance(data, dict) and isinstance(data.get("preset"), str) and data["preset"] in NETWORK_PRESETS:
            data = {**NETWORK_PRESETS[data["preset"]], **data}
        return data


class RbfNetworkSpec(NetworkBase):
    """``network.learner = "rbf"`` (MODEL.md section 7, nn-learners): one radial-basis-function network per joint,
    fitted to the whole set at each call (``motionlearn.learning.nn.rbf``); under the dependent structure a joint
    trains on the upstream joints' HAEA commands."""

    learner: Literal["rbf"] = Field(description="'rbf': a radial-basis-function network per joint")
    rbf_width: float = Field(
        0.3,
        gt=0,
        le=100,
        allow_inf_nan=False,
        description="rbf: the basis functions' width s, in input units (docs/spec.md says how it was chosen)",
    )
    rbf_ridge: float = Field(
        1e-3,
        ge=0,
        le=1,
        allow_inf_nan=False,
        description="rbf: the fit's ridge lambda, "
        "(K + lambda I) w = t: above 0 it smooths, and a sample far off the smooth fit fails",
    )

    @property
    def most_epochs(self) -> int:
        """Epochs of one training call at most: one fit."""
        return 1


MLP_ONLY = tuple(n for n in MlpNetworkSpec.model_fields if n not in NetworkBase.model_fields and n != "learner")
"""``network`` fields of the gaussian-mlp learner alone (an rbf network has none of them)."""
RBF_ONLY = tuple(n for n in RbfNetworkSpec.model_fields if n not in NetworkBase.model_fields and n != "learner")
"""``network`` fields of the rbf learner alone."""
LEARNER_FIELDS: dict[str, tuple[str, ...]] = {"gaussian-mlp": MLP_ONLY, "rbf": RBF_ONLY}
"""``network.learner`` -> the fields only its variant has."""
LEARNER_MODELS: dict[str, type[NetworkBase]] = {"gaussian-mlp": MlpNetworkSpec, "rbf": RbfNetworkSpec}
"""``network.learner`` -> its variant of the network group."""


def _learner_tag(value: Any) -> str | None:
    """The variant of a ``network`` input: its ``learner`` (a missing one: the default, gaussian-mlp)."""
    learner = value.get("learner", "gaussian-mlp") if isinstance(value, dict) else getattr(value, "learner", None)
    return learner if isinstance(learner, str) and learner in LEARNER_FIELDS else None


NetworkSpec = Annotated[
    Annotated[MlpNetworkSpec, Tag("gaussian-mlp")] | Annotated[RbfNetworkSpec, Tag("rbf")],
    Discriminator(
        _learner_tag,
        custom_error_type="network_learner",
        custom_error_message="network.learner: Input should be 'gaussian-mlp' or 'rbf' (an object with them)",
    ),
]
"""The ``network`` group: a discriminated union on ``network.learner`` (gaussian-mlp when left out)."""


def config_loc(loc: tuple[int | str, ...] | list[int | str]) -> list[str]:
    """A validation error's location in a run config as field names: the network union's variant tag
    (``network.rbf.rbf_width``) left out."""
    parts = [str(p) for p in loc]
    if len(parts) > 1 and parts[0] == "network" and parts[1] in LEARNER_FIELDS:
        del parts[1]
    return parts


def legacy_network(data: Any) -> Any:
    """A stored ``network`` dump of before the union (every field of every learner in one group) as today's
    variant: a gaussian-mlp network's rbf fields dropped, and an rbf network's gaussian-mlp ones when they hold
    their defaults (then its run is today's, number for number; an rbf run drew its start as a gaussian-mlp of its
    ``hidden`` would, so another ``hidden`` is another run, which stays unreadable). For stored data (checkpoints),
    never for a user's input, where a field of another learner is an error."""
    if not isinstance(data, dict) or data.get("learner") not in LEARNER_FIELDS:
        return data
    mlp = MlpNetworkSpec.model_validate({}).model_dump(mode="json")
    if data["learner"] == "rbf":
        return {k: v for k, v in data.items() if k not in MLP_ONLY or v != mlp[k]}
    return {k: v for k, v in data.items() if k not in RBF_ONLY}


NETWORK_PRESETS: dict[str, dict[str, Any]] = {
    "none": {},
    "neuroph-2.5": {
        "update_order": "library",
        "momentum": 0.25,
        "momentum_memory": "first-update-jump",
        "init_rule": "uniform",
        "init_range": 0.5,
    },
}
"""``network.preset`` -> the fields it sets (MODEL.md section 3: the source's library as of version 2.5)."""


def learner_of(name: str) -> str | None:
    """The learner whose own field ``name`` (a ``network`` field, without the group) is; None for a common one."""
    return next((learner for learner, own in LEARNER_FIELDS.items() if name in own), None)


def other_learner_paths(learner: str) -> set[str]:
    """The ``network.*`` paths of the learners other than ``learner`` (its variant of the group has none of them):
    an experiment's ``set`` applies such a field to the cells of its own learner only."""
    return {f"network.{n}" for name, fields in LEARNER_FIELDS.items() if name != learner for n in fields}
