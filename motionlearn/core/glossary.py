"""Every metric the protocols report, defined once: a name, a one-line description, a unit, a direction.

The CLI tables, ``motionlearn protocols --json``, ``GET /protocols/{name}``, the dashboard's column
tooltips, REPORT.md and the figures' axes all read this table, so a metric means the same thing
everywhere it is shown. Units:

- ``mu``: the source's *measure unit* of length (a pixel of its simulator; links are 80 mu long).
  Not micro-anything.
- ``deg``: degrees; ``s``: seconds; ``%``: percent.
- ``generations``, ``samples``, ``targets``, ``epochs``, ``points``: counts of those things.
- ``""``: a dimensionless number (a fitness, a share in [0, 1]).

``better`` says which way is good: ``"higher"``, ``"lower"``, or ``None`` where neither is (a count
that describes the run rather than grades it).

A protocol that reports a metric missing here (a plug-in) still works: :func:`lookup` returns an
entry whose description says it is undocumented, so nothing shown is ever blank or wrong.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal, Optional

Better = Optional[Literal["higher", "lower"]]

UNIT_WORDS = {
    "mu": "measure units (the source's pixels; a link is 80 mu)",
    "deg": "degrees",
    "s": "seconds",
    "%": "percent",
    "generations": "HAEA generations",
    "samples": "training samples",
    "targets": "targets",
    "epochs": "training epochs",
    "points": "grid points",
    "evaluations": "fitness evaluations (genomes scored)",
    "neurons": "neurons of a hidden layer",
    "": "no unit",
}


@dataclass(frozen=True)
class Metric:
    name: str
    label: str
    """A few words for an axis or a column header, without the unit."""
    description: str
    """One line: what is measured, over what."""
    unit: str = ""
    better: Better = None

    @property
    def axis_label(self) -> str:
        """``median distance to target DT_m (mu)``: words, the code name, the unit (``no unit`` if none)."""
        words = self.label if self.label == self.name.replace("_", " ") else f"{self.label} {self.name}"
        return f"{words} ({self.unit or 'no unit'})"

    def to_json(self) -> dict:
        return asdict(self)


def _m(name: str, label: str, description: str, unit: str = "", better: Better = None) -> Metric:
    return Metric(name, label, description, unit, better)


_ENTRIES = (
    # level 0: the motor and its fuzzy controller (step-response)
    _m("settling_time", "settling time", "time until the response stays within 2 % of the reference", "s", "lower"),
    _m(
        "settled",
        "settled",
        "1 if the response settles within 2 % before the end of the simulation, else 0",
        "",
        "higher",
    ),
    _m("overshoot_pct", "overshoot", "largest excursion past the reference, relative to the reference", "%", "lower"),
    _m(
        "final_error",
        "final error",
        "|reference - position| at the end of the simulation, normalized units",
        "",
        "lower",
    ),
    _m(
        "curve_spread",
        "curve spread",
        "largest gap between the normalized responses of different references",
        "",
        "lower",
    ),
    # level 0: the reaching problem (pareto-front)
    _m("points", "grid points", "genomes evaluated on the exhaustive grid", "points"),
    _m(
        "pareto_points", "Pareto points", "non-dominated points of (normalized distance, normalized movement)", "points"
    ),
    _m("best_distance", "distance of the best genome", "distance to target of the grid's best genome", "mu", "lower"),
    # level 1a: HAEA
    _m(
        "best_fitness",
        "best fitness",
        "fitness of the best genome found, -(alpha d_n + (1 - alpha) T_n), "
        "T_n = T_m / T_mmax with T_mmax = N x 240 (each motor's full range; fitness.t_mmax) "
        "(level2-learned: of the networks' movement, no search)",
        "",
        "higher",
    ),
    _m(
        "distance",
        "distance to target",
        "distance from the arm's end point to the target after the best genome's move",
        "mu",
        "lower",
    ),
    _m("generations", "generations", "HAEA generations until f_min was met or the limit G", "generations", "lower"),
    _m(
        "final_mean",
        "final population mean fitness",
        "mean fitness of the population after the last generation",
        "",
        "higher",
    ),
    _m("grid_best_fitness", "grid optimum", "exact best fitness over every genome of the grid", "", "higher"),
    _m(
        "grid_gap",
        "gap to the grid optimum",
        "grid optimum minus HAEA's best fitness (0: HAEA found the optimum)",
        "",
        "lower",
    ),
    _m(
        "f_min_feasible",
        "share of targets the grid can solve",
        "share of targets for which some genome of the grid beats f_min",
        "",
        None,
    ),
    # section 7: the controller in the evolution (haea-controller)
    _m("movement_deg", "movement", "T_m of the best genome: the sum over joints of |commanded angle|", "deg", "lower"),
    _m(
        "movement_time",
        "movement time",
        "time until every joint stays within 2 % of gamma_m of its command (sim.t if one has not arrived by then)",
        "s",
        "lower",
    ),
    _m("gain_mean", "controller gain", "the best genome's fuzzy controller gain, mean over motors", "", None),
    _m(
        "speed_scale_mean",
        "speed-input scale",
        "the best genome's speed-input scale w (the rule base reads v / w), mean over motors",
        "",
        None,
    ),
    # section 7: level 2, sequences of movements (level2-sequence)
    _m(
        "path_error",
        "path error",
        "mean over the waypoints of the distance from the end point to the waypoint after its movement",
        "mu",
        "lower",
    ),
    _m(
        "path_error_max",
        "largest path error",
        "largest distance from the end point to its waypoint over the path",
        "mu",
        "lower",
    ),
    _m(
        "movement_total",
        "total movement",
        "sum over the path's movements of the angles turned, sum |q_cmd - q_0|",
        "deg",
        "lower",
    ),
    _m("time_total", "total time", "sum over the path's movements of their movement times", "s", "lower"),
    # level 1b: the networks and the training process
    _m(
        "DT_m",
        "median distance to target",
        "median over the test targets of the distance reached by the networks alone",
        "mu",
        "lower",
    ),
    _m("f_m", "median fitness", "median over the test targets of the fitness of the networks' commands", "", "higher"),
    _m("TS_Total", "training-set size", "samples finally in the training set (accepted targets)", "samples", "higher"),
    _m(
        "generations_mean",
        "generations per target",
        "mean over processed targets of all HAEA generations spent on the target",
        "generations",
        "lower",
    ),
    _m(
        "generations_seeded",
        "generations of seeded searches",
        "mean generations of the searches seeded by the networks (each at most G_p): the source's G",
        "generations",
        "lower",
    ),
    _m(
        "seeded_fraction",
        "share of targets seeded",
        "share of processed targets that were near a trained one (d_NT < T_H)",
        "",
        None,
    ),
    _m(
        "seeded_success",
        "share of seeded searches reaching the fitness goal",
        "share of seeded searches that met f_min within G_p generations",
        "",
        "higher",
    ),
    _m(
        "restart_share",
        "share of generations in restarts",
        "share of all generations spent in random restarts after a failed seeded search",
        "",
        "lower",
    ),
    _m(
        "teacher_gain",
        "teacher's fitness gain",
        "mean over processed targets of the sample's fitness minus HAEA's best (training.teacher other than haea; below 0: fitness given up for coherence)",
        "",
        "higher",
    ),
    _m(
        "teacher_evaluations_mean",
        "teacher's evaluations",
        "fitness evaluations the teacher spent per processed target beyond HAEA's (training.teacher other than haea)",
        "evaluations",
        "lower",
    ),
    _m(
        "neighbour_jump_deg",
        "command jump to the nearest training target",
        "mean over training samples of the summed |q_i - q_i'| to the nearest other training target's commands",
        "deg",
        "lower",
    ),
    _m("targets_tried", "targets processed", "targets searched and trained on, new and re-queued", "targets"),
    _m("new_targets", "new targets", "new targets drawn (TS_size, or fewer when training stopped early)", "targets"),
    _m("queued_total", "targets re-queued", "targets put in the re-training queue", "targets"),
    _m(
        "dropped",
        "targets dropped",
        "failing targets not re-queued because the queue limit TS_RQ was reached",
        "targets",
        "lower",
    ),
    _m(
        "epochs_total",
        "training epochs",
        "epochs of back-propagation over all train calls and joints",
        "epochs",
        "lower",
    ),
    _m("threshold_initial", "initial threshold", "the nearby threshold T_H before the first target", "mu"),
    _m("threshold_final", "final threshold", "the nearby threshold T_H after the last target", "mu"),
    _m(
        "hidden_final",
        "hidden layer size at the end",
        "neurons of the first hidden layer after the last target (training.grow: the second grew with it)",
        "neurons",
    ),
    _m("grown", "times the layers grew", "times the hidden layers grew by a neuron (training.grow)", ""),
    _m(
        "turned_m",
        "median angle turned",
        "median over the test targets of the angle the networks' movement turns "
        "from its start pose, sum |q_cmd - q_0| (training.start = random)",
        "deg",
        "lower",
    ),
    _m(
        "stopped_early",
        "stopped early",
        "1 if the run stopped drawing new targets because T_H had converged "
        "(training.stop = threshold-converged), else 0; its mean is the share of such runs",
    ),
)

GLOSSARY: dict[str, Metric] = {m.name: m for m in _ENTRIES}

SHARES = frozenset({"settled", "f_min_feasible", "seeded_fraction", "seeded_success", "restart_share", "stopped_early"})
"""Metrics whose values are shares in [0, 1] (or 0/1 outcomes whose mean is one): figures draw their
intervals within [0, 1] and label their axes ``share``."""


def is_share(name: str) -> bool:
    return name in SHARES


def lookup(name: str) -> Metric:
    """The metric's entry; an explicit 'undocumented' entry for a name no protocol registered here."""
    found = GLOSSARY.get(name)
    if found is not None:
        return found
    return Metric(name, name.replace("_", " "), "undocumented metric (no glossary entry)", "", None)


def describe(names) -> list[dict]:
    """``[{"name", "label", "description", "unit", "better"}]`` for these metrics, in order."""
    return [lookup(n).to_json() for n in names]


def legend_lines(names) -> list[str]:
    """One plain line per metric, for under a CLI table or a report table."""
    lines = []
    for n in names:
        m = lookup(n)
        unit = f" [{m.unit}]" if m.unit else ""
        better = f" ({m.better} is better)" if m.better else ""
        lines.append(f"{m.name}{unit}: {m.description}{better}")
    return lines
