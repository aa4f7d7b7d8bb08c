"""The documented assumptions that can change a report's figures (MODEL.md [assumption]s and the choices
docs/spec.md records), each with the protocols it can change, read from their declarations; REPORT.md's
"Assumptions" section lists them (``study_report``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from motionlearn.study.protocols.base import Protocol
from motionlearn.study.protocols.registry import PROTOCOLS

# Which protocols an assumption can change, read from their declarations (``Protocol.family`` and
# ``Protocol.traits``, in each protocol's file): a new protocol of a family is covered without an edit here.
Selector = Callable[[Protocol], bool]


def family(*names: str) -> Selector:
    return lambda p: p.family in names


def trait(name: str) -> Selector:
    return lambda p: name in p.traits


def named(*names: str) -> Selector:
    return lambda p: p.name in names


def _dependent(p: Protocol) -> bool:
    return p.family == "nn" and p.base_config().network.structure == "dependent"


EVERY = family("level0", "haea", "nn")
"""Every protocol of the study (the plug-ins of family 'other' are not)."""


def _varied_randomly(p: Protocol) -> bool:
    """Several cells of a random protocol of the study: they share each run's stream (common random numbers)."""
    return EVERY(p) and len(p.cells) > 1 and not p.deterministic


NN = family("nn")


def _from_poses(p: Protocol) -> bool:
    """An nn protocol with movements from random start poses (``training.start``) in some cell."""
    return p.family == "nn" and (
        p.base_config().training.start == "random" or any(c.get("training.start") == "random" for c in p.cells)
    )


REACHING = trait("reaching")
SEARCHING = trait("searching")


@dataclass(frozen=True)
class Assumption:
    """A documented assumption (MODEL.md [assumption], or a choice docs/spec.md records) that can change a figure."""

    name: str
    choice: str
    where: str
    """Where it is documented (MODEL.md section, docs/spec.md)."""
    applies: Selector
    """Which protocols' tables or figures it can change (from their declarations)."""
    figures: str
    """What in those protocols it changes."""
    field: str | None = None
    """The RunConfig field that overrides it (None: not a field)."""

    @property
    def affects(self) -> tuple[str, ...]:
        """The registered protocols it can change, in the registry's order (of those it applies to, the ones that
        read its field: a protocol that ignores ``targets.sampler`` draws no target)."""
        return tuple(
            name
            for name, p in PROTOCOLS.items()
            if self.applies(p) and (self.field is None or p.reads_path(self.field))
        )


ASSUMPTIONS: tuple[Assumption, ...] = (
    # ---- the [assumption]s of MODEL.md (docs/spec.md, "Fields")
    Assumption(
        "Fuzzy sets: shapes and ranges",
        "two complementary shoulders (N, P) over [-1, 1] per input",
        "MODEL.md §1 (fuzzy controller)",
        EVERY,
        "every simulated movement: the step-response curves and table, hence every distance and fitness",
    ),
    Assumption(
        "Exact sensors",
        "r, phi and d_T are exact (the sensors group's noise is section 7's nn-noisy)",
        "MODEL.md §1 (sensors)",
        REACHING,
        "every distance/fitness table and figure; the networks' inputs",
    ),
    Assumption(
        "Target sampler",
        "area-uniform over the reachable workspace (rejection within 1 mu)",
        "MODEL.md §1 (targets); docs/spec.md (workspace sampler)",
        REACHING,
        "which targets are drawn: the Pareto-front target, the HAEA protocols' fixed targets, the nn "
        "training and test targets (DT_m, f_m, TS_Total, distance histograms, arm figures)",
        "targets.sampler",
    ),
    Assumption(
        "Vision distance V_m",
        "each arm's own reach (the other reading: 240 mu for every arm of 3 DOF or fewer); never below the reach",
        "MODEL.md §1 (sensors); docs/spec.md",
        REACHING,
        "d_n in every fitness (best fitness, f_m, which targets meet f_min) and the networks' input r / V_m",
        "robot.vision",
    ),
    Assumption(
        "A motor's angle in T_mmax",
        "the full range, 240 (MODEL.md section 2; the other reading, the old "
        "default: the joint limit, 120, which doubles T_n)",
        "MODEL.md §2 (fitness); docs/spec.md",
        REACHING,
        "T_n in every fitness: which targets can meet f_min at all (f_min_feasible), generations, the poses chosen",
        "fitness.t_mmax",
    ),
    Assumption(
        "Initial weights",
        "U(-0.5, 0.5)",
        "MODEL.md §3",
        NN,
        "TS_Total, DT_m, f_m; distance histograms and arm figures",
        "network.init_range",
    ),
    Assumption(
        "Plain back-propagation",
        "momentum 0 (the source library's default was 0.25)",
        "MODEL.md §3",
        NN,
        "when the networks reach e_NN: TS_Total, DT_m, f_m and every nn figure",
        "network.momentum",
    ),
    Assumption(
        "Epoch error",
        "mean of each pattern's error as it is presented, before its update",
        "docs/spec.md (network.error_measure)",
        NN,
        "when training stops (e_NN): TS_Total, epochs, DT_m, f_m",
        "network.error_measure",
    ),
    Assumption(
        "Update order",
        "textbook (hidden deltas before the output layer's update; the library's order is an option)",
        "MODEL.md §3",
        NN,
        "the trained weights: every nn table and figure",
        "network.update_order",
    ),
    Assumption(
        "Dependent inputs in training",
        "joint k's upstream inputs are the HAEA solution's commands",
        "MODEL.md §3 (dependent structure)",
        _dependent,
        "DT_m, f_m, TS_Total of the dependent networks; their figures",
        "network.dependent_inputs",
    ),
    Assumption(
        "Seeding HAEA from the networks",
        "one individual encodes the networks' commands, the rest are its bit-mutants",
        "MODEL.md §4",
        trait("seeded"),
        "generations_mean, the threshold history, DT_m, f_m",
        "seeded.seeding",
    ),
    Assumption(
        "Threshold step beta",
        "0.1",
        "MODEL.md §4",
        trait("seeded"),
        "the threshold-history figure, generations_mean",
        "seeded.beta",
    ),
    # ---- choices where MODEL.md is silent (docs/spec.md, "Assumptions where MODEL.md is silent"; training.py)
    Assumption(
        "Fixed targets shared by every run",
        "the protocols' random targets are drawn once from the experiment seed; runs repeat the search, not the draw",
        "docs/spec.md (protocols)",
        trait("fixed-targets"),
        "the std over runs is the search's alone; the per-target tables and bars",
    ),
    Assumption(
        "Common random numbers across cells",
        "a run's stream depends on (seed, run index) only, so cells "
        "share it (nn cells with the same robot share training and test targets)",
        "docs/spec.md (protocols); docs/architecture.md",
        _varied_randomly,
        "differences between rows of a table are less noisy than with independent draws",
    ),
    Assumption(
        "Step-response references and settling",
        "references ±0.25, ±0.5, ±0.75, ±1 on both plants; a "
        "response outside the 2 % band at t counts settled = 0 with settling time t",
        "docs/spec.md (protocols)",
        named("step-response"),
        "the step-response table and figure",
    ),
    Assumption(
        "Controller timing",
        "u_k from y_k and v_k = (y_k - y_(k-1))/dt, held over the RK4 step; the movement's result is y at t",
        "docs/spec.md (level 0)",
        EVERY,
        "the step-response curves; every final joint angle",
    ),
    Assumption(
        "HAEA draws and ties",
        "roulette, tournament of 4 with replacement (may draw itself), ties go to the "
        "offspring, rates floored at 1e-12, strict best > f_min checked after every generation",
        "docs/spec.md (HAEA)",
        SEARCHING,
        "best fitness, distance and generations; the convergence curves",
    ),
    Assumption(
        "Training process details",
        "TS_RQ = floor(5/4 TS_size), FIFO re-training queue, retraining from the "
        "current weights (no roll-back), test commands clipped to the joint range, DT_m and f_m as medians",
        "motionlearn/learning/training.py (module notes)",
        NN,
        "TS_Total, DT_m, f_m and every nn figure",
    ),
    Assumption(
        "Encoding the networks' commands",
        "nearest code, clipped to the range, ties to the even code; G_p = max(1, G // D)",
        "docs/spec.md (level 0); motionlearn/learning/training.py",
        trait("seeded"),
        "generations_mean, the threshold history",
    ),
    Assumption(
        "Reported spread",
        "sample standard deviation (ddof 1) over runs",
        "docs/spec.md (protocols)",
        EVERY,
        "every ± in every table and error bar",
    ),
    Assumption(
        "Start poses",
        "uniform in the joint limits, one per processed target and per test target, from the "
        "run's poses stream; each movement starts at rest (a sequence drops the residual velocity at t_S); "
        "d_NT compares targets only",
        "motionlearn/learning/poses.py; docs/spec.md (beyond the source)",
        _from_poses,
        "every figure of the movements from poses: DT_m, f_m, turned_m, TS_Total, path error",
    ),
)
