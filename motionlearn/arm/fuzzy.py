"""Zero-order Sugeno fuzzy position controller (MODEL.md section 1).

Inputs: error ``e = ref - y`` and motor speed ``v``. Each has two complementary
shoulder sets over [-1, 1] (mu_P = clip((x + 1) / 2, 0, 1), mu_N = 1 - mu_P).
Rules (AND = min or product):

    (e N, v N) -> 0    (e N, v P) -> -1    (e P, v N) -> +1    (e P, v P) -> 0

Accumulation per distinct singleton (the two 0-rules share singleton 0) is max
or sum; defuzzification is the centre of gravity over the singletons, 0 when
nothing fires. The controller output is incremental: u_k = u_(k-1) + gain*out.
"""

from __future__ import annotations

import numpy as np

AND_OPS = ("min", "prod")
ACCUMULATIONS = ("max", "sum")


def rule_base(and_op: str = "min", accumulation: str = "max"):
    """The inference as a function f(e, v) of arrays, options bound once (the simulator's hot path)."""
    if and_op not in AND_OPS:
        raise ValueError(f"and_op must be one of {AND_OPS}, got {and_op!r}")
    if accumulation not in ACCUMULATIONS:
        raise ValueError(f"accumulation must be one of {ACCUMULATIONS}, got {accumulation!r}")
    conj = np.minimum if and_op == "min" else np.multiply
    accumulate = np.maximum if accumulation == "max" else np.add
    maximum, minimum, tiny = np.maximum, np.minimum, np.finfo(np.float64).smallest_subnormal

    def infer(e, v):
        e_pos = minimum(maximum((e + 1.0) * 0.5, 0.0), 1.0)
        v_pos = minimum(maximum((v + 1.0) * 0.5, 0.0), 1.0)
        e_neg = 1.0 - e_pos
        v_neg = 1.0 - v_pos
        fire_minus = conj(e_neg, v_pos)  # -> -1
        fire_plus = conj(e_pos, v_neg)  # -> +1
        acc_zero = accumulate(conj(e_neg, v_neg), conj(e_pos, v_pos))  # both -> 0: one singleton
        # Centre of gravity over singletons -1, 0, +1 (singleton 0 adds weight, no moment).
        moment = fire_plus - fire_minus
        weight = fire_minus + acc_zero + fire_plus
        # Nothing fires -> weight = moment = 0 -> 0 / tiny = 0; otherwise exactly moment / weight.
        # (With complementary sets some rule always fires, weight >= 1/4, but keep the rule.)
        return moment / maximum(weight, tiny)

    return infer


def fuzzy_output(e, v, and_op: str = "min", accumulation: str = "max"):
    """Crisp controller output in [-1, 1], elementwise over broadcastable e and v."""
    infer = rule_base(and_op, accumulation)
    return infer(np.asarray(e, dtype=np.float64), np.asarray(v, dtype=np.float64))


def incremental_step(u_prev, e, v, gain: float, and_op: str = "min", accumulation: str = "max"):
    """u_k = u_(k-1) + gain * fuzzy_output(e_k, v_k)."""
    return u_prev + gain * fuzzy_output(e, v, and_op, accumulation)
