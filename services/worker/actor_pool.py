"""HAEA evaluation on a pool of Ray actors (EvoTorch's ``num_actors`` model), chosen by a measured break-even.

``ActorPool(n)`` holds n actors for the life of a run task; ``pool.wrap(problem)`` sends the problem once (the
object store, one ``load`` per actor) and returns a ``motionlearn.search.haea.Problem`` whose batched ``evaluate``
splits the genomes into contiguous chunks, one per actor, and concatenates the answers in order. Fitness is
computed row by row, so the numbers are those of ``problem.evaluate`` on the whole batch and ``run_haea`` gives
the same result (tests/services/worker/test_worker.py). ``ActorPoolProblem(problem, n)`` is the one-problem form (its own pool).

When it pays (``worth_splitting``): a generation's evaluation costs, in-process, what ``motionlearn.study.cost_model``
says (table lookups: microseconds; ``haea.evaluation = "simulate"``: the batched simulator over 2P genomes,
milliseconds), and split, ``ACTOR_ROUND_TRIP`` plus that share per actor. The pool is used when the split
is faster and the cluster has an idle CPU (``idle_cpus``): with the measured round trip that is the simulate
evaluator from about P = 75 (3 DOF), never the table (``bench/population.py`` measured the round trip and
the evaluations/s; on 2 cores that a study keeps busy the pool was never faster). A problem that draws random
numbers as it evaluates (noisy sensors' ``measure``) is never split: its draws must stay in order.

Settings: ``Settings.population_actors`` (``MOTIONLEARN_POPULATION_ACTORS``, default 0: off). CPU accounting:
the queue worker already runs one run per CPU, so the actors ask for none (``num_cpus=0``) and share the cores
with the runs: on a machine whose cores are all busy with runs, splitting gains nothing.
"""

from __future__ import annotations

import uuid
from typing import Any, Callable

import numpy as np
import ray

from motionlearn.study import cost_model
from motionlearn.core.spec import RunConfig

ACTOR_ROUND_TRIP = 1.1e-2
"""Seconds of one evaluate call on an actor and back, 2 genomes: 10.8 ms measured on the 2 cores at load 6
(``python -m bench.population --quick`` beside a study, docs/benchmarks.md); a quiet machine is likely faster,
which only makes the rule cautious."""


@ray.remote(max_restarts=0)
class _Evaluator:
    def __init__(self) -> None:
        self.problems: dict[str, Any] = {}

    def load(self, token: str, problem: Any) -> None:
        self.problems = {token: problem}  # one problem at a time: a run searches one target after another

    def evaluate(self, token: str, genomes: np.ndarray) -> np.ndarray:
        return np.asarray(self.problems[token].evaluate(genomes), dtype=np.float64)

    def node(self) -> str:
        """The address of the node this actor runs on (bench.population says where the pool's actors are)."""
        return ray.util.get_node_ip_address()


class ActorPool:
    """``num_actors`` evaluators, kept for the problems of a run."""

    def __init__(self, num_actors: int, *, num_cpus_per_actor: float = 0.0) -> None:
        if num_actors < 1:
            raise ValueError("num_actors must be at least 1")
        # SPREAD: over the cluster's nodes, best effort (bench.population prints where they went)
        self.actors = [
            _Evaluator.options(num_cpus=num_cpus_per_actor, scheduling_strategy="SPREAD").remote()
            for _ in range(num_actors)
        ]

    def wrap(self, problem: Any, *, min_chunk: int = 1) -> PooledProblem:
        return PooledProblem(self, problem, min_chunk=min_chunk)

    def close(self) -> None:
        for actor in self.actors:
            ray.kill(actor)
        self.actors = []


class PooledProblem:
    """A picklable Problem evaluated by a pool's actors; other attributes (``details``...) are the local copy's."""

    def __init__(self, pool: ActorPool, problem: Any, *, min_chunk: int = 1) -> None:
        self.pool, self.problem = pool, problem
        self.genome_length = problem.genome_length
        self.min_chunk = max(1, int(min_chunk))
        self.evaluations = 0
        self.token = uuid.uuid4().hex
        ref = ray.put(problem)
        for actor in pool.actors:  # an actor runs its calls in order: the load comes before any evaluate
            actor.load.remote(self.token, ref)

    def evaluate(self, genomes: np.ndarray) -> np.ndarray:
        g = np.ascontiguousarray(genomes)
        n = int(g.shape[0])
        if n == 0:
            return np.zeros(0, dtype=np.float64)
        parts = min(len(self.pool.actors), max(1, n // self.min_chunk))
        chunks = np.array_split(g, parts)
        refs = [actor.evaluate.remote(self.token, chunk) for actor, chunk in zip(self.pool.actors, chunks)]
        self.evaluations += n
        return np.concatenate(ray.get(refs))

    def __getattr__(self, name: str) -> Any:
        problem = self.__dict__.get("problem")
        if problem is None:
            raise AttributeError(name)
        return getattr(problem, name)


class ActorPoolProblem(PooledProblem):
    """One problem on a pool of its own (closed with the problem)."""

    def __init__(self, problem: Any, num_actors: int, *, num_cpus_per_actor: float = 1.0, min_chunk: int = 1) -> None:
        super().__init__(ActorPool(num_actors, num_cpus_per_actor=num_cpus_per_actor), problem, min_chunk=min_chunk)

    def close(self) -> None:
        self.pool.close()

    def __enter__(self) -> ActorPoolProblem:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def generation_seconds(cfg: RunConfig) -> float:
    """One generation's evaluation in-process, at most 2P genomes (``motionlearn.study.cost_model``' constants)."""
    if cfg.haea.evaluation == "simulate":
        return cost_model.generation_simulation(cfg, cfg.haea.population)[1]
    return cost_model.HAEA_EVALUATION * 2 * cfg.haea.population


def worth_splitting(problem: Any, cfg: RunConfig, actors: int, round_trip: float = ACTOR_ROUND_TRIP) -> bool:
    """Whether ``actors`` evaluate a generation sooner than this process (module doc)."""
    if actors < 2 or getattr(problem, "measure", None) is not None:
        return False
    alone = generation_seconds(cfg)
    return round_trip + alone / actors < alone


def idle_cpus() -> bool:
    """Whether the cluster has a CPU no task holds: actors on cores that every run already keeps busy only slow
    the runs down (bench.population on the 2 busy cores: never faster)."""
    return ray.available_resources().get("CPU", 0.0) >= 1.0


def population_wrapper(actors: int) -> tuple[Callable[[Any, RunConfig], Any] | None, Callable[[], None]]:
    """(``RunContext.problem_wrapper`` for a task, its closer): the pool starts on the first problem worth
    splitting, so a run whose searches never pay starts no actor. ``actors`` 0 or 1: (None, no-op)."""
    if actors < 2:
        return None, lambda: None
    state: dict[str, ActorPool] = {}

    def wrap(problem: Any, cfg: RunConfig) -> Any:
        if not worth_splitting(problem, cfg, actors) or not idle_cpus():
            return problem
        if "pool" not in state:
            state["pool"] = ActorPool(actors)
        return state["pool"].wrap(problem)

    def close() -> None:
        if "pool" in state:
            state.pop("pool").close()

    return wrap, close
