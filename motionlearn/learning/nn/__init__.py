"""The per-joint networks' trainer (MODEL.md section 3, level 1b): torch-free at run time.

- ``state``: ``NetworkState`` (flat float64 parameters, the layout) and ``TrainReport``;
- ``kernels``: the compiled trainer: the update rule written once (``kernels.rule``), the
  scalar and lane kernels built from it (``kernels.drivers``), the vector layer, the x86-only
  floating-point switch, and the path choice (x86 / generic / scalar, all the same numbers);
- ``dispatch``: ``train`` and ``predict`` (which kernel runs a call); ``engine``: ``TrainingEngine`` (many calls in one
  kernel's lanes); ``reference``: the numpy oracle; ``torch_batch``: the non-faithful
  full-batch Adam option (imports torch when used).
"""

from motionlearn.learning.nn.engine import TrainingEngine
from motionlearn.learning.nn.kernels import KERNELS, PRECISIONS, kernel_path, precision_of
from motionlearn.learning.nn.kernels.vector import exp_nonpositive, vector_exp_nonpositive
from motionlearn.learning.nn.reference import forward_reference, predict_reference, reference_step, train_reference
from motionlearn.learning.nn.state import (
    NetworkState,
    TrainReport,
    base_width,
    joint_inputs,
    joint_size,
    nguyen_widrow_beta,
    output_targets,
)
from motionlearn.learning.nn.dispatch import predict, train

__all__ = [
    "NetworkState",
    "TrainReport",
    "train",
    "predict",
    "train_reference",
    "predict_reference",
    "reference_step",
    "forward_reference",
    "TrainingEngine",
    "PRECISIONS",
    "KERNELS",
    "kernel_path",
    "precision_of",
    "joint_inputs",
    "base_width",
    "joint_size",
    "nguyen_widrow_beta",
    "output_targets",
    "exp_nonpositive",
    "vector_exp_nonpositive",
]
