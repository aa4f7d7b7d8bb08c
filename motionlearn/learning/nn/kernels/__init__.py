"""The compiled trainer: one update rule (``rule``), its drivers (``drivers``), and which path runs.

A *path* says how the kernels are built for this CPU; every path gives the float64 rule the
scalar kernel's numbers, bit for bit (tests force each one):

- ``"x86"``: 4 float64 (8 float32) lanes, one 256-bit AVX2 register, and for the float32
  options the MXCSR flush-to-zero (``fpenv``). Only on x86 CPUs.
- ``"generic"``: 2 float64 (4 float32) lanes, a 128-bit vector every SIMD CPU has (NEON,
  SSE2, VSX), target-independent LLVM IR only. What any other CPU runs.
- ``"scalar"``: one lane, the scalar kernel everywhere (the reference the others equal).
- ``"auto"`` (the default): "x86" on x86, "generic" elsewhere.

The choice is an argument (``train(..., kernel=...)``, ``TrainingEngine(..., kernel=...)``),
never a module setting. The precision options (``MlpNetworkSpec.precision``) are the other axis:
"float64" is the rule; "float32", "float64-fma", "float32-fma" are named, non-default options
that change the rounding (float32 storage and arithmetic and/or fused multiply-adds). The
float32 options flush subnormals only on the x86 path, so their numbers can differ between
paths (float64 never does).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionlearn.learning.nn.kernels.drivers import SPECIALIZED, kernel
from motionlearn.learning.nn.kernels.fpenv import X86, flushes
from motionlearn.core.spec import MlpNetworkSpec

__all__ = ["KERNELS", "PRECISIONS", "KernelPath", "kernel_path", "precision_of", "kernel", "SPECIALIZED"]

KERNELS = ("auto", "x86", "generic", "scalar")

PRECISIONS = ("float64", "float32", "float64-fma", "float32-fma")
"""Arithmetic of the faithful trainer (``MlpNetworkSpec.precision``, default "float64")."""


@dataclass(frozen=True)
class KernelPath:
    """How the kernels of one path are built: lanes per vector and the float32 environment."""

    name: str
    lanes64: int
    lanes32: int
    engine64: int  # float64 lanes of TrainingEngine, which has many jobs to fill them with

    def lanes(self, dtype) -> int:
        """Lanes for one call's joints (3 joints: 4 lanes leave one idle, 8 would leave five)."""
        return self.lanes64 if np.dtype(dtype) == np.float64 else self.lanes32

    def engine_lanes(self, dtype) -> int:
        """Lanes for TrainingEngine. docs/benchmarks.md: on the x86 path 8 float64 lanes step
        1.14x faster per update than 4 with every lane busy (12 slower, 16 no faster), but a
        real 4-run batch was no faster on 8 (lanes half empty), so the engine keeps 4."""
        return self.engine64 if np.dtype(dtype) == np.float64 else self.lanes32

    def flush(self, dtype) -> bool:
        return flushes(dtype, self.name)


_PATHS = {
    "x86": KernelPath("x86", 4, 8, 4),  # 256-bit registers
    "generic": KernelPath("generic", 2, 4, 2),
    "scalar": KernelPath("scalar", 1, 1, 1),
}


def kernel_path(name: str = "auto") -> KernelPath:
    """The path for a kernel choice (``KERNELS``); "auto" picks this CPU's."""
    if name == "auto":
        name = "x86" if X86 else "generic"
    if name not in _PATHS:
        raise ValueError(f"kernel must be one of {KERNELS}, got {name!r}")
    if name == "x86" and not X86:
        raise ValueError("kernel 'x86' needs an x86 CPU; use 'auto' or 'generic'")
    return _PATHS[name]


def precision_of(spec: MlpNetworkSpec) -> tuple[type, bool]:
    """(dtype, fused) of the spec's precision."""
    precision = spec.precision
    if precision not in PRECISIONS:  # a spec built with model_copy skips validation
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return (np.float32 if precision.startswith("float32") else np.float64), precision.endswith("-fma")
