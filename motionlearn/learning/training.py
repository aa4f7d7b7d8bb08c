"""Level 1b: the training process with a re-training queue, testing, and the
improved (seeded) loop (MODEL.md sections 3 and 4).

One run = ``TrainingProcess.start(cfg, rng, seeded=...)``: ``step()`` processes one
target (search with HAEA, add the sample, train, maybe remove and queue it),
``finish()`` tests the networks and returns the ``RunResult``.
``run_training`` drives it, reports progress, saves checkpoints and resumes
from one. ``to_bytes`` / ``from_bytes`` serialize the whole state (an ``.npz``
in memory holding float arrays and one JSON header; no pickle), and a resumed
run gives exactly the result of an uninterrupted one.

Random streams. The run's generator is split once, with
``rng.spawn(4)``, into four independent streams, so that (for a given run seed)
runs of different cells with the same robot, sampler and sizes share their
training and test targets (common random numbers), however much searching
they do:

- ``init``: the networks' initial weights (``NetworkState.init``), then
  T_H ~ U(threshold_init) (seeded loop only);
- ``targets``: the TS_size new training targets, drawn at the start in one
  ``sample_targets`` call;
- ``test``: the ``training.test_targets`` test targets, drawn at the start;
- ``search``: every HAEA call and the seeding mutations, in processing order.

(``Generator.spawn`` derives the children from the generator's SeedSequence,
so they do not depend on draws already taken from ``rng``; ``RunContext.rng()``
gives a fresh generator per run.)

Choices where MODEL.md is silent, each an **[assumption]**:

- ``TS_RQ = floor(queue_factor * TS_size)`` (an integer; 75/100/125 for the
  source's 60/80/100). A failed target is queued while ``queued_total <
  TS_RQ``, where ``queued_total`` counts every queueing (a target queued twice
  counts twice), otherwise it is dropped. So the run processes at most
  ``TS_size + TS_RQ`` targets.
- The queue is FIFO; new targets come first, then the queue is popped until
  empty (queued targets that fail again are re-queued under the same limit).
- The training sets hold the samples in insertion order; a failed sample is
  the last one and is removed from every set. The networks are then retrained
  on the reduced sets from their current weights (not rolled back to the
  weights before the failed sample). The outcome of that retraining is
  recorded but triggers nothing further (no more samples are removed), and
  with an empty reduced set it is a no-op.
- A training call's failure = any joint ending at I_NN epochs with error >=
  e_NN (``TrainReport.converged`` false for some joint).
- Dependent structure, ``network.dependent_inputs = "haea"``: the upstream
  inputs of every sample are the HAEA solution's normalized commands (the same
  numbers as the targets). ``"network"``: in every training call (the one with
  the new sample and the retraining after a removal) joint k's upstream
  inputs are the outputs of the nets of joints 0..k-1 on the set's inputs,
  computed inside that same call right after net k-1 has finished training in
  it (``nn.train`` trains the nets in joint order and chains).
- Testing: the networks run chained (dependent structure), their normalized
  outputs are scaled by gamma_m and clipped to [-gamma_m, gamma_m] (a linear
  output neuron can leave the range; the motors' command range is the joint
  range), simulated with the batched simulator from home; d_T and the fitness
  (alpha, commanded angles of the clipped commands for T_m) per target. DT_m
  and f_m are medians (numpy, mean of the two middle values for an even
  count).
- Seeded loop: the seeded branch applies to every processed target (new or
  popped from the queue; a queued target has no trained sample yet). d_NT is
  the Euclidean distance (mu) to the closest target whose sample is in the
  training set. With no trained target yet the target is "not near" and T_H
  is left unchanged (there is no d_NT; d_NT is recorded as null).
  ``G_p = max(1, G // D)`` (floor; at least one generation). The networks'
  command (chained prediction, scaled by gamma_m, clipped) is encoded with
  ``genomes_from_commands``; ``"one-plus-mutants"``: individual 0 is that
  genome, individuals 1..P-1 are copies with each bit flipped with p = 1/L
  (one ``search.random((P-1, L))`` draw); ``"all-copies"``: P copies. The
  seeded search "meets f_min" when ``HaeaResult.reached_f_min`` (so with
  ``haea.f_min = null`` it never does and always falls back). After a missed
  seeded search ``T_H = max(0, T_H - beta * d_NT)`` and HAEA runs again from
  a random population with the full G; the second search's answer is used.
- Generations per target = the sum of the generations performed by all HAEA
  calls for that target (seeded G_p part + fallback); ``generations_mean`` is
  its mean over all processed targets (new and queued). ``seeded_fraction`` =
  processed targets that took the seeded branch / processed targets;
  ``seeded_success`` = seeded searches that met f_min / seeded searches (NaN
  if none). ``targets_tried`` = processed targets (TS_size new + queue pops);
  ``epochs_total`` = epochs of every training call summed over joints.
- Sensors are exact by default (MODEL.md's): the networks see exact (r, phi)
  and HAEA exact distances. With ``sensors`` sigmas above 0 (MODEL.md section 7,
  ``motionlearn.arm.sensors``) a target is perceived once each time it is processed
  (the sample's inputs and the seeded loop's d_NT use the perceived position,
  the networks' seed command their inputs), every HAEA evaluation measures d_T
  with noise, and each test target is perceived once at the end; the noise comes
  from the fifth stream, ``sensors`` (``rng.spawn(5)``: the first four are the
  same as before it existed), which an exact run never draws from.
- ``training.start = "random"`` (MODEL.md section 7, level 1b from a pose;
  ``motionlearn.learning.poses``): every training and test movement starts at a pose
  drawn from the sixth stream, ``poses``; with ``network.pose_inputs`` the
  networks see it. A home run never draws from it.
- ``training.stop = "threshold-converged"`` (MODEL.md section 7, seeded loop
  only; the default ``"fixed"`` is the source's): after each new target, if
  the threshold's range over the last ``stop_window`` processed targets is at
  most ``stop_tolerance`` times its mean, no further new target is drawn
  (``stopped_at`` = new targets tried so far); the queued targets are still
  processed. Every random draw is the fixed run's up to that point, so such a
  run's records are a prefix of the fixed run's with the same seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from motionlearn.learning import nn
from motionlearn.arm.kinematics import Arm
from motionlearn.learning.diagnostics import seeded_generations, training_diagnostics
from motionlearn.search.fitness import ReachProblem, fitness_terms, genomes_from_commands, movement_max
from motionlearn.learning.nn import NetworkState
from motionlearn.learning.nn.rbf import RbfState, rbf_bytes, rbf_predict
from motionlearn.learning import checkpoints
from motionlearn.learning import torch_format
from motionlearn.learning.policies import make_growth_rule, make_learner, make_stop_rule, threshold_converged
from motionlearn.search.haea import run_haea
from motionlearn.learning.poses import Poses, with_pose
from motionlearn.core.results import RunResult
from motionlearn.arm.sensors import Sensors
from motionlearn.arm.sim import Simulator
from motionlearn.core.spec import RunConfig
from motionlearn.arm.targets import sample_targets
from motionlearn.search.coherence import make_teacher
from motionlearn.core.digest import READ_ONLY_WITH, config_digest  # noqa: F401 (re-exported)
from motionlearn.learning.progress import TrainingWork, training_work

__all__ = [
    "TrainingProcess",
    "run_training",
    "queue_limit",
    "seeded_generations",
    "seed_population",
    "evaluate_networks",
    "weights_bytes",
    "load_weights",
    "CHECKPOINT_FORMAT",
    "threshold_converged",
]

CHECKPOINT_FORMAT = checkpoints.FORMAT
STREAMS = ("init", "targets", "test", "search", "sensors", "poses")
# ------------------------------------------------------------------ small helpers


def queue_limit(training) -> int:
    """TS_RQ = floor(queue_factor * TS_size) [assumption: floor]."""
    return int(math.floor(training.queue_factor * training.size + 1e-9))


def seed_population(genome: np.ndarray, population: int, rng: np.random.Generator, seeding: str) -> np.ndarray:
    """HAEA's initial population from one genome (MODEL.md section 4 [assumption]).

    "one-plus-mutants": row 0 = genome, rows 1.. = genome with per-bit flips of
    probability 1/L (one ``rng.random((P-1, L))`` draw); "all-copies": P copies.
    """
    genome = np.asarray(genome, dtype=np.uint8).reshape(-1)
    length = genome.size
    pop = np.repeat(genome[None, :], population, axis=0)
    if seeding == "one-plus-mutants":
        if population > 1:
            flips = rng.random((population - 1, length)) < 1.0 / length
            pop[1:] ^= flips.astype(np.uint8)
    elif seeding != "all-copies":
        raise ValueError(f"unknown seeding {seeding!r}")
    return pop


def _f(x) -> float | None:
    """A JSON-safe float (None for NaN / inf)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def network_commands(
    state: NetworkState, arm: Arm, points: np.ndarray, inputs: np.ndarray | None = None, poses: np.ndarray | None = None
) -> np.ndarray:
    """The networks' commands in degrees, chained, clipped to the joint range, [n, N]; ``inputs``: the
    networks' inputs as perceived (noisy sensors), default the exact ones of ``points``. Networks with pose
    inputs given only (r, phi) columns get the start ``poses`` (degrees, broadcastable; default home)."""
    if inputs is None:
        inputs = arm.network_inputs(np.asarray(points, dtype=np.float64).reshape(-1, 2))
    if state.base > inputs.shape[1]:  # network.pose_inputs: the pose's columns after (r/V_m, phi/180)
        inputs = with_pose(inputs, np.zeros(arm.joints) if poses is None else poses, arm.joint_limit)
    normalized = rbf_predict(state, inputs) if isinstance(state, RbfState) else nn.predict(state, inputs)
    return np.clip(normalized * arm.joint_limit, -arm.joint_limit, arm.joint_limit)


_network_commands = network_commands  # the earlier private name


def evaluate_networks(
    state: NetworkState,
    cfg: RunConfig,
    targets_xy: np.ndarray,
    *,
    arm=None,
    sim=None,
    inputs: np.ndarray | None = None,
    starts: np.ndarray | None = None,
) -> dict:
    """Run the networks only on the targets (``inputs``: as perceived, with the pose columns of pose inputs;
    default exact); simulate (``starts``: each movement's start pose in degrees, default home); per-target
    d_T and fitness against the true targets, and the medians."""
    arm = arm if arm is not None else Arm.from_spec(cfg.robot)
    sim = sim if sim is not None else Simulator.from_config(cfg)
    targets_xy = np.asarray(targets_xy, dtype=np.float64).reshape(-1, 2)
    commands = _network_commands(state, arm, targets_xy, inputs)
    achieved = np.asarray(sim.final_angles(commands, start_deg=starts), dtype=np.float64)
    terms = fitness_terms(
        commands,
        achieved,
        targets_xy,
        arm,
        cfg.fitness.alpha,
        t_mmax=movement_max(arm, cfg.fitness.t_mmax),
        start_deg=starts,
    )
    d_T = np.asarray(terms["d_T"], dtype=np.float64)
    fit = np.asarray(terms["fitness"], dtype=np.float64)
    return {
        "targets": targets_xy,
        "commands": commands,
        "achieved": achieved,
        "d_T": d_T,
        "fitness": fit,
        "T_m": np.asarray(terms["T_m"], dtype=np.float64),
        "DT_m": float(np.median(d_T)),
        "f_m": float(np.median(fit)),
    }


def weights_bytes(state: NetworkState | RbfState) -> bytes:
    """The torch state_dict bytes of the ``ArmNetworks`` holding ``state``'s weights, as ``torch.load`` reads
    them (an rbf learner's: its centres and weights as an ``.npz``, ``nn.rbf.rbf_bytes``)."""
    if isinstance(state, RbfState):
        return rbf_bytes(state)
    # torch.save's format written without torch (learning/torch_format.py): a process that finishes a run
    # no longer imports torch (about 2.6 s of CPU in each Ray worker and pool process)
    return torch_format.state_dict_bytes(*torch_format.arm_state_dict(state))


def load_weights(data: bytes, cfg: RunConfig) -> NetworkState:
    """A ``NetworkState`` (zero momentum) from the ``weights`` artifact of a run of ``cfg`` (an ``RbfState`` for
    ``network.learner = rbf``)."""
    return make_learner(cfg).load(data, make_growth_rule(cfg))


# ------------------------------------------------------------------ the process


@dataclass
class _Counters:
    processed: int = 0  # targets processed (new + queue pops)
    new_tried: int = 0  # new targets tried (<= TS_size)
    queued_total: int = 0  # every queueing
    dropped: int = 0
    accepted: int = 0
    epochs_total: int = 0
    seeded_count: int = 0
    seeded_success: int = 0
    generations_sum: int = 0
    stopped_at: int | None = None  # training.stop = threshold-converged: new targets tried when it stopped
    failing: int = 0  # failed samples in a row (training.grow)
    grown: int = 0  # times the hidden layers grew (training.grow)


@dataclass
class TrainingProcess:
    """The mutable state of one run of the training process; see the module doc."""

    cfg: RunConfig
    seeded: bool
    streams: dict[str, np.random.Generator]
    state: NetworkState
    new_targets: np.ndarray  # [TS_size, 2]
    test_targets: np.ndarray  # [test_targets, 2]
    test_poses: np.ndarray | None  # [test_targets, N] degrees (training.start = random), else None
    threshold: float | None
    threshold_initial: float | None = None
    set_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    set_seen: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # the targets as perceived
    set_inputs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    set_commands: np.ndarray | None = None  # normalized HAEA commands [m, N]
    queue: list[list[float]] = field(default_factory=list)  # FIFO of target (x, y)
    counters: _Counters = field(default_factory=_Counters)
    trained_records: list[dict[str, Any]] = field(default_factory=list)
    histories: dict[str, list[float]] = field(default_factory=dict)

    # ---------------------------------------------------------------- set-up

    @classmethod
    def start(cls, cfg: RunConfig, rng: np.random.Generator, *, seeded: bool = False) -> TrainingProcess:
        make_stop_rule(cfg).check(seeded)
        arm = Arm.from_spec(cfg.robot)
        children = rng.spawn(len(STREAMS))
        streams = dict(zip(STREAMS, children))
        state = make_learner(cfg).initial(streams["init"], cfg.robot.joints)
        threshold = None
        if seeded:
            lo, hi = cfg.seeded.threshold_init
            threshold = float(streams["init"].uniform(lo, hi))
        new_targets = np.asarray(
            sample_targets(streams["targets"], cfg.training.size, arm, cfg.targets), dtype=np.float64
        )
        test_targets = np.asarray(
            sample_targets(streams["test"], cfg.training.test_targets, arm, cfg.targets), dtype=np.float64
        )
        test_poses = Poses(cfg, streams["poses"]).draw(cfg.training.test_targets)
        proc = cls(
            cfg=cfg,
            seeded=bool(seeded),
            streams=streams,
            state=state,
            new_targets=new_targets.reshape(-1, 2),
            test_targets=test_targets.reshape(-1, 2),
            test_poses=test_poses,
            threshold=threshold,
            threshold_initial=threshold,
        )
        proc.set_commands = np.zeros((0, cfg.robot.joints))
        proc.set_inputs = np.zeros((0, nn.base_width(cfg.robot.joints, cfg.network)))
        proc.histories = {"generations": [], "ts_size": []}
        if seeded:
            proc.histories["threshold"] = []
        proc._init_runtime()
        return proc

    def _init_runtime(self) -> None:
        self.arm = Arm.from_spec(self.cfg.robot)
        self.sim = Simulator.from_config(self.cfg)
        self.ts_rq = queue_limit(self.cfg.training)
        self.sensors = Sensors(self.cfg.sensors, self.arm, self.streams["sensors"])
        self.poses = Poses(self.cfg, self.streams["poses"])
        self.train_fn: Callable[..., nn.TrainReport] | None = None  # None: nn.train
        self.teacher = make_teacher(self.cfg)
        self.learner = make_learner(self.cfg)
        self.growth = make_growth_rule(self.cfg)
        self.stop_rule = make_stop_rule(self.cfg)

    # ---------------------------------------------------------------- progress

    @property
    def drawing(self) -> bool:
        """Whether the next target is a new one (else a queued one)."""
        return self.counters.new_tried < self.cfg.training.size and self.counters.stopped_at is None

    @property
    def done(self) -> bool:
        return not self.drawing and not self.queue

    @property
    def total_planned(self) -> int:
        """TS_size + targets queued so far (the progress total)."""
        return self.cfg.training.size + self.counters.queued_total

    @property
    def ts_total(self) -> int:
        return int(self.set_xy.shape[0])

    def work(self) -> TrainingWork:
        """Pattern presentations done and the estimated total (``motionlearn.learning.progress``: the ETA)."""
        c = self.counters
        return training_work(
            self.trained_records,
            ts=self.ts_total,
            new_left=self.cfg.training.size - c.new_tried if self.drawing else 0,
            queue=len(self.queue),
            queue_left=self.ts_rq - c.queued_total,
            joints=self.cfg.robot.joints,
            max_iterations=self.cfg.network.most_epochs,
        )

    # ---------------------------------------------------------------- one target

    def _next_target(self) -> tuple[np.ndarray, str]:
        if self.drawing:
            target = self.new_targets[self.counters.new_tried]
            self.counters.new_tried += 1
            return target.copy(), "new"
        x, y = self.queue.pop(0)
        return np.array([x, y], dtype=np.float64), "queue"

    def _search(self, problem, target: np.ndarray, inputs: np.ndarray, seen: np.ndarray) -> dict[str, Any]:
        """HAEA for one target: plain (random population) or the seeded branch of section 4. ``inputs`` and
        ``seen``: the target's network inputs and position as perceived [1, 2] (exact sensors: the target's)."""
        cfg, rng = self.cfg, self.streams["search"]
        info: dict[str, Any] = {"seeded": False, "seed_met_f_min": None, "d_NT": None}
        if not self.seeded:
            res = run_haea(problem, cfg.haea, rng)
            info.update(result=res, generations=int(res.generations), evaluations=int(res.evaluations))
            return info

        d_nt = None
        if self.ts_total:
            d_nt = float(np.min(np.hypot(*(self.set_seen - seen).T)))
        info["d_NT"] = d_nt
        beta = float(cfg.seeded.beta)
        if d_nt is not None and d_nt < self.threshold:
            info["seeded"] = True
            commands = np.nan_to_num(_network_commands(self.state, self.arm, target[None, :], inputs), nan=0.0)
            genome = np.asarray(
                genomes_from_commands(commands, cfg.haea.bits, cfg.robot.joint_limit), dtype=np.uint8
            ).reshape(-1)
            pop = seed_population(genome, cfg.haea.population, rng, cfg.seeded.seeding)
            res = run_haea(
                problem, cfg.haea, rng, initial_population=pop, generations=seeded_generations(cfg.haea, cfg.seeded)
            )
            generations, evaluations = int(res.generations), int(res.evaluations)
            info["seed_met_f_min"] = bool(res.reached_f_min)
            if not res.reached_f_min:
                self.threshold = max(0.0, self.threshold - beta * d_nt)
                res = run_haea(problem, cfg.haea, rng)
                generations += int(res.generations)
                evaluations += int(res.evaluations)
        else:
            if d_nt is not None:
                self.threshold = self.threshold + beta * d_nt
            res = run_haea(problem, cfg.haea, rng)
            generations, evaluations = int(res.generations), int(res.evaluations)
        info.update(result=res, generations=generations, evaluations=evaluations)
        return info

    def _train(self) -> nn.TrainReport:
        report = self.learner.train(self.state, self.set_inputs, self.set_commands, self.train_fn)
        self.counters.epochs_total += int(np.sum(report.epochs))
        return report

    def _neighbour_commands(self, seen: np.ndarray) -> np.ndarray | None:
        """The commands (degrees) of the training sample whose target, as perceived, is nearest ``seen`` [1, 2]
        (ties: the earlier sample); None with an empty set. What the coherent teachers choose by."""
        if not self.ts_total:
            return None
        k = int(np.argmin(np.hypot(*(self.set_seen - seen).T)))
        return self.set_commands[k] * self.cfg.robot.joint_limit

    def step(self) -> dict[str, Any]:
        """Process one target (MODEL.md section 3 steps 2-5, with section 4 when seeded); returns its record."""
        if self.done:
            raise RuntimeError("the training process is finished")
        cfg = self.cfg
        target, source = self._next_target()
        inputs, seen = self.sensors.see(target[None, :])
        pose = self.poses.draw()
        inputs = self.poses.inputs(inputs, pose)
        problem = ReachProblem(cfg, target, start_deg=pose, measure=self.sensors.measurer)
        searched = self.teacher.wrap(problem) if self.teacher.wraps else problem
        info = self._search(searched, target, inputs, seen)
        res = info["result"]
        best = np.asarray(res.best_genome, dtype=np.uint8)
        answer = self.teacher.answer(searched, res, self._neighbour_commands(seen), self.streams["search"])
        details = problem.details(best[None, :])
        taught = (
            details if self.teacher.name == "haea" else problem.details(np.asarray(answer, dtype=np.uint8)[None, :])
        )
        commands_deg = np.asarray(taught["commands"], dtype=np.float64).reshape(-1)
        normalized = commands_deg / cfg.robot.joint_limit

        # step 4: add the sample to every set and train every network
        self.set_xy = np.vstack([self.set_xy, target[None, :]])
        self.set_seen = np.vstack([self.set_seen, seen])
        self.set_inputs = np.vstack([self.set_inputs, inputs])
        self.set_commands = np.vstack([self.set_commands, normalized[None, :]])
        report = self._train()
        record: dict[str, Any] = {
            "x": float(target[0]),
            "y": float(target[1]),
            "source": source,
            "generations": info["generations"],
            "evaluations": info["evaluations"],
            "haea_fitness": _f(res.best_fitness),
            "haea_d_T": _f(np.asarray(details["d_T"]).reshape(-1)[0]),
            "commands": [float(c) for c in commands_deg],
            "seeded": bool(info["seeded"]),
            "seed_met_f_min": info["seed_met_f_min"],
            "d_NT": _f(info["d_NT"]),
            "epochs": [int(e) for e in report.epochs],
            "error": [_f(e) for e in report.error],
        }
        if taught is not details:  # training.teacher: the sample is not HAEA's answer (HAEA's figures above)
            record["teacher_fitness"] = _f(np.asarray(taught["fitness"]).reshape(-1)[0])
            record["teacher_d_T"] = _f(np.asarray(taught["d_T"]).reshape(-1)[0])
            if self.teacher.evaluations:
                record["teacher_evaluations"] = int(self.teacher.evaluations)
        if not self.sensors.exact:
            record["seen"] = [float(v) for v in seen[0]]
        if pose is not None:
            record["start"] = [float(q) for q in pose]
            record["haea_T_m"] = _f(np.asarray(details["T_m"]).reshape(-1)[0])
        if report.all_converged:
            record["outcome"] = "accepted"
            self.counters.accepted += 1
        else:
            # step 5: remove the sample from every set, retrain on the reduced sets, queue or drop
            self.set_xy = self.set_xy[:-1]
            self.set_seen = self.set_seen[:-1]
            self.set_inputs = self.set_inputs[:-1]
            self.set_commands = self.set_commands[:-1]
            retrain = self._train()
            record["retrain_epochs"] = [int(e) for e in retrain.epochs]
            record["retrain_converged"] = bool(retrain.all_converged)
            if self.counters.queued_total < self.ts_rq:
                self.queue.append([float(target[0]), float(target[1])])
                self.counters.queued_total += 1
                record["outcome"] = "queued"
            else:
                self.counters.dropped += 1
                record["outcome"] = "dropped"

        c = self.counters
        c.processed += 1
        c.generations_sum += info["generations"]
        self.state = self.growth.after_sample(self.state, record, c, self.streams["init"])
        if info["seeded"]:
            c.seeded_count += 1
            c.seeded_success += int(bool(info["seed_met_f_min"]))
        record["threshold"] = _f(self.threshold)
        record["ts_size"] = self.ts_total
        self.trained_records.append(record)
        self.histories["generations"].append(float(info["generations"]))
        self.histories["ts_size"].append(float(self.ts_total))
        if self.seeded:
            self.histories["threshold"].append(float(self.threshold))
            if self.drawing and self.stop_rule.stops(self.histories["threshold"]):
                c.stopped_at = c.new_tried
                record["stopped"] = True
        return record

    # ---------------------------------------------------------------- the end

    def finish(self, *, with_weights: bool = True) -> RunResult:
        """Test the trained networks on the test targets; the run's RunResult."""
        if not self.done:
            raise RuntimeError("finish() before every target was processed")
        test_inputs, _ = self.sensors.see(self.test_targets)
        tested = evaluate_networks(
            self.state,
            self.cfg,
            self.test_targets,
            arm=self.arm,
            sim=self.sim,
            inputs=self.poses.inputs(test_inputs, self.test_poses),
            starts=self.test_poses,
        )
        c = self.counters
        if c.accepted != self.ts_total:  # pragma: no cover - an invariant
            raise AssertionError(f"accepted {c.accepted} != TS_Total {self.ts_total}")
        diagnostics = training_diagnostics(self.cfg, self.trained_records, seeded=self.seeded)
        metrics: dict[str, Any] = {
            "DT_m": tested["DT_m"],
            "f_m": tested["f_m"],
            "TS_Total": self.ts_total,
            "generations_mean": c.generations_sum / c.processed if c.processed else float("nan"),
            "targets_tried": c.processed,
            "new_targets": c.new_tried,
            "queued_total": c.queued_total,
            "dropped": c.dropped,
            "epochs_total": c.epochs_total,
        }
        if self.seeded:
            metrics["seeded_fraction"] = c.seeded_count / c.processed if c.processed else float("nan")
            metrics["seeded_success"] = c.seeded_success / c.seeded_count if c.seeded_count else float("nan")
            metrics["threshold_initial"] = float(self.threshold_initial)
            metrics["threshold_final"] = float(self.threshold)
        metrics.update(self.stop_rule.metrics(c.stopped_at))  # fixed, no growth: nothing (the faithful metrics)
        metrics.update(self.growth.metrics(c, self.state))
        if self.test_poses is not None:  # from a pose: the angle the test movements turn (T_m), median and mean
            metrics["turned_m"] = float(np.median(tested["T_m"]))
        # the diagnostics come from the records alone (diagnostics.py, which the report also uses on stored
        # results); where they restate a counter above, both are the same ratio of the same integers
        metrics.update({k: v for k, v in diagnostics.items() if k not in metrics})
        tested_records = [
            {
                "x": float(t[0]),
                "y": float(t[1]),
                "d_T": float(d),
                "fitness": float(f),
                "commands": [float(v) for v in cmd],
            }
            for t, d, f, cmd in zip(tested["targets"], tested["d_T"], tested["fitness"], tested["commands"])
        ]
        if self.test_poses is not None:
            for record, pose in zip(tested_records, self.test_poses):
                record["start"] = [float(q) for q in pose]
        artifacts = {"weights": weights_bytes(self.state)} if with_weights else {}
        return RunResult(
            metrics=metrics,
            histories={k: list(v) for k, v in self.histories.items()},
            records={"trained": [dict(r) for r in self.trained_records], "tested": tested_records},
            artifacts=artifacts,
        )

    # ---------------------------------------------------------------- checkpoints

    def to_bytes(self) -> bytes:
        """The whole state as an in-memory ``.npz``: float arrays + one JSON header (no pickle)."""
        hidden, params, velocity = self.learner.checkpoint(self.state)
        header = {
            "seeded": self.seeded,
            "hidden": hidden,  # grown sizes (None: an rbf learner)
            "threshold": self.threshold,
            "threshold_initial": self.threshold_initial,
            "queue": self.queue,
            "counters": vars(self.counters),
            "records": self.trained_records,
            "histories": self.histories,
            "streams": {name: self.streams[name].bit_generator.state for name in STREAMS},
        }
        arrays = {
            "params": params,  # an rbf learner is refitted from the set
            "velocity": velocity,
            "new_targets": self.new_targets,
            "test_targets": self.test_targets,
            **({} if self.test_poses is None else {"test_poses": self.test_poses}),
            "set_xy": self.set_xy,
            "set_seen": self.set_seen,
            "set_inputs": self.set_inputs,
            "set_commands": self.set_commands,
        }
        return checkpoints.encode(header, arrays, self.cfg)

    @classmethod
    def from_bytes(cls, cfg: RunConfig, data: bytes, *, seeded: bool = False) -> TrainingProcess:
        """Resume from ``to_bytes`` output (or a checkpoint of an earlier format, ``checkpoints.READERS``); the
        config (and seeded flag) must be the one that wrote it."""
        header, arrays = checkpoints.read(data, cfg, seeded)
        base = nn.base_width(cfg.robot.joints, cfg.network)
        state = make_learner(cfg).restore(
            header.get("hidden"),
            arrays,
            arrays["set_inputs"].reshape(-1, base),
            arrays["set_commands"].reshape(-1, cfg.robot.joints),
        )
        streams = {}
        for name in STREAMS:
            gen = np.random.Generator(np.random.PCG64(0))
            gen.bit_generator.state = header["streams"][name]
            streams[name] = gen
        proc = cls(
            cfg=cfg,
            seeded=bool(header["seeded"]),
            streams=streams,
            state=state,
            new_targets=arrays["new_targets"].reshape(-1, 2),
            test_targets=arrays["test_targets"].reshape(-1, 2),
            test_poses=arrays["test_poses"].reshape(-1, cfg.robot.joints) if "test_poses" in arrays else None,
            threshold=header["threshold"],
            threshold_initial=header["threshold_initial"],
            set_xy=arrays["set_xy"].reshape(-1, 2),
            set_seen=arrays["set_seen"].reshape(-1, 2),
            set_inputs=arrays["set_inputs"].reshape(-1, base),
            set_commands=arrays["set_commands"].reshape(-1, cfg.robot.joints),
            queue=[list(map(float, q)) for q in header["queue"]],
            counters=_Counters(**header["counters"]),
            trained_records=list(header["records"]),
            histories={k: list(v) for k, v in header["histories"].items()},
        )
        proc._init_runtime()
        return proc


# ------------------------------------------------------------------ driver


def run_training(
    cfg: RunConfig,
    rng: np.random.Generator,
    *,
    seeded: bool = False,
    progress: Callable[..., None] | None = None,
    checkpoint: bytes | None = None,
    save_checkpoint: Callable[[bytes], None] | None = None,
    checkpoint_every: int = 1,
    train_fn: Callable[..., nn.TrainReport] | None = None,
) -> RunResult:
    """One run of the training process (section 3), or of the improved loop (section 4) when ``seeded``.

    ``progress(done=, total=, queue=, ts=, work_done=, work_total=)`` is called after every target
    (``RunContext.report`` fits). With ``save_checkpoint`` the whole state is
    saved after every ``checkpoint_every`` processed targets; ``checkpoint``
    (bytes from an earlier attempt) resumes it, ignoring ``rng``. ``train_fn``
    replaces ``nn.train`` (same signature and results: ``batched.SharedTrainer``).
    """
    if checkpoint_every < 1:
        raise ValueError("checkpoint_every must be at least 1")
    if checkpoint is not None:
        proc = TrainingProcess.from_bytes(cfg, checkpoint, seeded=seeded)
    else:
        proc = TrainingProcess.start(cfg, rng, seeded=seeded)
    proc.train_fn = train_fn
    while not proc.done:
        proc.step()
        if progress is not None:
            work = proc.work()
            progress(
                done=proc.counters.processed,
                total=proc.total_planned,
                queue=len(proc.queue),
                ts=proc.ts_total,
                work_done=work.done,
                work_total=work.total,
            )
        if save_checkpoint is not None and proc.counters.processed % checkpoint_every == 0:
            save_checkpoint(proc.to_bytes())
    return proc.finish()
