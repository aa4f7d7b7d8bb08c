"""nn-coherent (MODEL.md section 7, from the source's own diagnosis: the search may find different movements for
similar targets, "an incoherence in the learned movements"): the seeded loop with a model-free coherent teacher
against the source's teacher (HAEA's best genome), on the same seeds.

Each DOF of nn-seeded (2, 3 and 4) is two cells: ``training.teacher = haea`` (exactly nn-seeded's cell) and
``training.teacher = COHERENT_TEACHER``, the mechanism of ``motionlearn.search.coherence`` that the measurement against
nn-seeded chose: ``neighbour-ridge`` (the climb from the neighbour's and HAEA's answers moving one or two joints'
codes a step at a time, then the coherent choice). On nn-seeded's cells, 8 paired runs (float32-fma; reports/
2026-12-25-ridge), it gave DT_m 15.4 mu against HAEA's answers' 61.4 at 3 DOF (p 0.008; the grid's coherent
optimum 13.7, ``neighbour-descent`` 28.7, ``coherence-term`` 35.5, ``neighbour-refine`` 48.4, ``archive``
48.8) and 5.9 against 24.5 at 2 DOF (the grid's coherent optimum 12.0), at about 110 and 45 fitness
evaluations a sample beyond HAEA's (docs/teachers.md). A model-free teacher uses only the past samples' targets and commands and the
search's own evaluations: no kinematics, no grid. HAEA still runs as usual (so the seeded loop's threshold,
generations and random streams are nn-seeded's); only the sample's commands change. The runs of a DOF share
their training and test targets and initial weights.
"""

from __future__ import annotations

from motionlearn.study.protocols.nn import HAEA_AS_ROBOTS, ROBOT_CELLS, SEEDED_LOOP_METRICS, seeded_loop

__all__ = ["COHERENT_TEACHER", "NN_COHERENT", "COHERENT_PROTOCOLS"]

COHERENT_TEACHER = "neighbour-ridge"
"""The model-free teacher of the coherent cells, chosen by measurement (module doc)."""

COHERENT_METRICS = (*SEEDED_LOOP_METRICS, "teacher_gain", "teacher_evaluations_mean")

NN_COHERENT = seeded_loop(
    "nn-coherent",
    f"Section 7: the seeded loop with a model-free coherent teacher ({COHERENT_TEACHER}: answers for neighbouring "
    "targets that agree, from past samples and the search's own evaluations) against HAEA's answers, 2/3/4 DOF, "
    "same seeds.",
    COHERENT_METRICS,
    {**HAEA_AS_ROBOTS, "network.structure": "dependent", "seeded.D": 4},
    tuple({**robot, "training.teacher": teacher} for robot in ROBOT_CELLS for teacher in ("haea", COHERENT_TEACHER)),
    source_study=False,
)

COHERENT_PROTOCOLS = (NN_COHERENT,)
