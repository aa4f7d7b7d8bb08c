"""Many independent trainings in the lanes of one kernel (``TrainingEngine``).

TrainingEngine trains the nets of many independent ``train`` calls (other runs, other cells
with the same architecture and rule) in the lanes of the lane kernel: a lane holds one joint of
one call (a "job"), with its own set, pattern counter, epoch counter and stop; when a job stops
its lane takes the next queued job, so the lanes stay full whatever the joints of one call do.
Each job's arithmetic is the one rule's, so (float64) every call's result is the one ``train``
gives, bit for bit. Supported: the "during-epoch" error and HAEA upstream inputs (no chaining);
other calls are trained by ``train`` when they are submitted.

One engine serves every call whose spec has its ``rule_key`` (hidden sizes and the rule the
kernel is built and called with), whatever its joints, structure or shared inputs: calls of other
cells and protocols (``submit(..., spec=...)``). Jobs are padded to the engine's input width NIN,
the widest it was built for (``inputs``): a job with fewer inputs has zero inputs and zero
weights in the extra columns, which add exact zeros at the end of every sum and never move
(``rule`` module doc), so padding changes no number (tests/study/test_batched.py checks it against the
unpadded call).
"""

from __future__ import annotations

import numpy as np

from motionlearn.learning.nn.jobs import aligned, job_inputs, pack_joints, unpack_joint
from motionlearn.learning.nn.kernels import kernel, kernel_path, precision_of
from motionlearn.learning.nn.state import (
    NetworkState,
    TrainReport,
    as_matrix,
    base_width,
    joint_inputs,
    joint_size,
    new_report,
    output_targets,
    start_call,
    upstream_work,
)
from motionlearn.learning.nn.dispatch import train
from typing import TypeGuard

from motionlearn.core.spec import MlpNetworkSpec, NetworkBase


def rule_key(spec: MlpNetworkSpec) -> tuple:
    """What the lane kernel is built and called with: calls whose specs share it can share an engine's lanes
    (joints, structure and shared inputs are the call's own; the engine pads its jobs' inputs)."""
    return (
        tuple(int(h) for h in spec.hidden),
        spec.precision,
        float(spec.sigma),
        float(spec.learning_rate),
        float(spec.momentum),
        spec.update_order,
        float(spec.error_limit),
        int(spec.max_iterations),
        spec.output,
    )


def engine_supports(spec: NetworkBase) -> TypeGuard[MlpNetworkSpec]:
    """Whether the engine's lanes train this spec's calls (others are trained by ``train`` when submitted; an rbf
    network by its own fit)."""
    return (
        isinstance(spec, MlpNetworkSpec)
        and spec.trainer == "faithful"
        and spec.error_measure == "during-epoch"
        and not (spec.structure == "dependent" and spec.dependent_inputs == "network")
    )


def call_width(joints: int, spec: NetworkBase) -> int:
    """The widest input of a call's joints (the NIN its jobs need)."""
    return int(joint_inputs(int(joints), spec.structure, base_width(int(joints), spec)).max())


class TrainingEngine:
    """Trains the networks of many independent ``train`` calls together, lanes refilled as jobs stop.

    For one architecture (``spec``'s hidden sizes and structure, ``joints``) and one training
    rule (``spec``; its ``precision`` too). Use ``train_many`` for a batch, or ``submit`` +
    ``advance`` to keep feeding calls as earlier ones finish (e.g. the next call of each of
    several runs). Results equal ``train``'s (float64: bit for bit). ``kernel``: the compiled
    path (``kernels.KERNELS``); ``lanes`` overrides its lane count (benchmarks). ``inputs``: the
    jobs' input width, at least what ``spec`` at ``joints`` needs (wider: room for the calls of other
    cells with the same ``rule_key``, passed with their own spec to ``submit``).
    """

    def __init__(
        self,
        spec: MlpNetworkSpec,
        joints: int,
        kernel: str = "auto",
        lanes: int | None = None,
        inputs: int | None = None,
    ):
        self.spec = spec
        self.key = rule_key(spec)
        self.joints = int(joints)
        self.kernel = kernel
        self.path = kernel_path(kernel)
        self.dtype, self.fused = precision_of(spec)
        self.W = int(lanes) if lanes else self.path.engine_lanes(self.dtype)
        self.flush = self.path.flush(self.dtype)
        self.hidden = tuple(int(h) for h in spec.hidden)
        self.base = base_width(self.joints, spec)
        self.in_features = joint_inputs(self.joints, spec.structure, self.base)
        self.NIN = max(int(self.in_features.max()), int(inputs or 0))
        self.S = joint_size(self.NIN, *self.hidden)
        self.supported = engine_supports(spec)
        W, S = self.W, self.S
        self.PL, self.VL = aligned(S * W, self.dtype), aligned(S * W, self.dtype)
        self.XL, self.TL, self.TOT = aligned(self.NIN * W, self.dtype), aligned(W, self.dtype), aligned(W, self.dtype)
        self.lane_job = np.full(W, -1, np.int64)
        self.lane_p = np.zeros(W, np.int64)
        self.lane_epochs = np.zeros(W, np.int64)
        self._reset_jobs()
        self._calls: dict[int, dict] = {}
        self._next_ticket = 0
        self._done: list[tuple[int, TrainReport]] = []
        self.steps = np.zeros(2, np.int64)  # kernel steps, lanes used in them (``lane_use``)

    @property
    def lane_use(self) -> float:
        """Share of the lanes that held a job, over every kernel step so far (1.0: always full)."""
        return float(self.steps[1] / (self.steps[0] * self.W)) if self.steps[0] else float("nan")

    def _reset_jobs(self) -> None:
        self.JP = np.zeros(0, self.dtype)
        self.JV = np.zeros(0, self.dtype)
        self.XJ = np.zeros(0, self.dtype)
        self.TJ = np.zeros(0, self.dtype)
        self.job_row = np.zeros(0, np.int64)
        self.job_n = np.zeros(0, np.int64)
        self.job_epochs = np.zeros(0, np.int64)
        self.job_error = np.zeros(0)
        self.job_converged = np.zeros(0, np.bool_)
        self.job_call: list[tuple[int, int]] = []  # (ticket, joint)
        self.queue = np.zeros(0, np.int64)
        self.head = 0

    def _compact(self) -> None:
        """Drop the tables' rows of stopped jobs (keeps queued jobs and those in lanes), renumbering jobs."""
        in_lanes = [int(j) for j in self.lane_job if j >= 0]
        live = np.array(sorted(in_lanes + [int(j) for j in self.queue[self.head :]]), dtype=np.int64)
        new_id = np.full(self.job_n.size, -1, np.int64)
        new_id[live] = np.arange(live.size)
        S, NIN = self.S, self.NIN
        self.JP = self.JP.reshape(-1, S)[live].reshape(-1)
        self.JV = self.JV.reshape(-1, S)[live].reshape(-1)
        rows = np.concatenate(
            [np.arange(r, r + n) for r, n in zip(self.job_row[live], self.job_n[live])] or [np.zeros(0, np.int64)]
        )
        self.XJ = self.XJ.reshape(-1, NIN)[rows].reshape(-1)
        self.TJ = self.TJ[rows]
        self.job_n = self.job_n[live]
        self.job_row = (
            np.concatenate([[0], np.cumsum(self.job_n)[:-1]]).astype(np.int64) if live.size else self.job_n.copy()
        )
        self.job_epochs = self.job_epochs[live]
        self.job_error = self.job_error[live]
        self.job_converged = self.job_converged[live]
        self.job_call = [self.job_call[j] for j in live]
        self.queue = new_id[self.queue[self.head :]]
        self.head = 0
        for lane in range(self.W):
            if self.lane_job[lane] >= 0:
                self.lane_job[lane] = new_id[self.lane_job[lane]]

    @property
    def busy(self) -> bool:
        return bool(self._calls)

    @property
    def waiting(self) -> int:
        """Submitted calls whose reports ``advance`` has not returned yet."""
        return len(self._calls) + len(self._done)

    def accepts(self, spec: MlpNetworkSpec, joints: int) -> bool:
        """Whether ``submit(..., spec=spec)`` of a ``joints``-joint call goes to these lanes (same rule, fits NIN)."""
        return rule_key(spec) == self.key and call_width(joints, spec) <= self.NIN

    def submit(self, state: NetworkState, inputs, upstream, targets, spec: MlpNetworkSpec | None = None) -> int:
        """Queue one train() call (its state is updated in place when it completes); returns its ticket.

        ``spec``: the call's own (``train``'s argument), of another cell or protocol; its ``rule_key``
        must be the engine's and its joints' inputs at most NIN wide. None: the engine's spec and joints.
        """
        if spec is None:
            spec = self.spec
            if state.joints != self.joints:
                raise ValueError(f"engine is for {self.joints} joints, state has {state.joints}")
        elif rule_key(spec) != self.key:
            raise ValueError(f"the call's network rule {rule_key(spec)} is not the engine's {self.key}")
        state.check(spec)
        width = int(state.in_features.max())
        if width > self.NIN:
            raise ValueError(f"the call's networks take {width} inputs, the engine's jobs at most {self.NIN}")
        joints = state.joints
        inputs = np.ascontiguousarray(inputs, dtype=np.float64)
        n = inputs.shape[0]
        inputs = as_matrix(inputs, n, state.base, "inputs")
        targets = as_matrix(targets, n, joints, "targets")
        ticket = self._next_ticket
        self._next_ticket += 1
        if not engine_supports(spec) or n == 0:
            self._done.append((ticket, train(state, inputs, upstream, targets, spec, kernel=self.kernel)))
            return ticket
        U = upstream_work(state, n, upstream, False)
        start_call(state, spec)  # (train does this itself for the calls above)
        targets = output_targets(targets, spec.output)
        if not self._calls:  # nothing in flight: start the job tables afresh
            self._reset_jobs()
        elif self.job_n.size > 64 + 2 * (self.queue.size - self.head + self.W):
            self._compact()
        first = self.job_n.size
        jp, jv = pack_joints(state, self.NIN, self.dtype)
        xj = job_inputs(inputs, U, state.in_features, self.NIN, self.dtype)
        rows = self.XJ.size // self.NIN
        self.JP = np.concatenate([self.JP, jp.reshape(-1)])
        self.JV = np.concatenate([self.JV, jv.reshape(-1)])
        self.XJ = np.concatenate([self.XJ, xj.reshape(-1)])
        self.TJ = np.concatenate([self.TJ, np.ascontiguousarray(targets.T, dtype=self.dtype).reshape(-1)])
        self.job_row = np.concatenate([self.job_row, rows + n * np.arange(joints, dtype=np.int64)])
        self.job_n = np.concatenate([self.job_n, np.full(joints, n, np.int64)])
        self.job_epochs = np.concatenate([self.job_epochs, np.zeros(joints, np.int64)])
        self.job_error = np.concatenate([self.job_error, np.zeros(joints)])
        self.job_converged = np.concatenate([self.job_converged, np.zeros(joints, np.bool_)])
        self.job_call += [(ticket, k) for k in range(joints)]
        self.queue = np.concatenate([self.queue, first + np.arange(joints, dtype=np.int64)])
        self._calls[ticket] = {"state": state, "left": joints, "report": new_report(joints)}
        return ticket

    def advance(self) -> list[tuple[int, TrainReport]]:
        """Train until at least one submitted call completes; its (ticket, report) pairs, states updated."""
        done, self._done = self._done, []
        if done or not self._calls:
            return done
        spec, (h1, h2), dt = self.spec, self.hidden, self.dtype
        run = kernel("lanes", self.W, dt, self.fused, self.hidden, self.flush, self.NIN)
        finished = np.zeros(self.W, np.int64)
        S = self.S
        while not done:
            self.head, count = run(
                self.PL, self.VL, self.JP, self.JV, self.XJ, self.TJ, self.job_row, self.job_n, self.queue,
                self.head, self.NIN, h1, h2, dt(spec.learning_rate), dt(spec.momentum),
                spec.update_order == "library", float(spec.error_limit), int(spec.max_iterations),
                dt(1.0 / (float(spec.sigma) * float(spec.sigma))), self.lane_job, self.lane_p, self.lane_epochs,
                self.TOT, self.XL, self.TL, self.job_epochs, self.job_error, self.job_converged, finished, False,
                self.steps, spec.output == "gaussian",
            )  # fmt: skip
            for job in finished[:count]:
                ticket, k = self.job_call[job]
                call = self._calls[ticket]
                state, report = call["state"], call["report"]
                unpack_joint(state, k, self.JP[job * S : (job + 1) * S], self.JV[job * S : (job + 1) * S], self.NIN)
                report.epochs[k] = self.job_epochs[job]
                report.error[k] = self.job_error[job]
                report.converged[k] = self.job_converged[job]
                call["left"] -= 1
                if call["left"] == 0:
                    del self._calls[ticket]
                    done.append((ticket, report))
            if count == 0 and not done:  # pragma: no cover - an invariant (jobs queued but none ran)
                raise RuntimeError("TrainingEngine: no job progressed")
        return done

    def train_many(self, items) -> list[TrainReport]:
        """[(state, inputs, upstream, targets), ...] -> their reports, as train() on each (states updated)."""
        tickets = [self.submit(*item) for item in items]
        reports: dict[int, TrainReport] = {}
        while len(reports) < len(tickets):
            reports.update(self.advance())
        return [reports[t] for t in tickets]
