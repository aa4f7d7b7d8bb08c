"""HAEA evaluation on a pool of Ray actors (EvoTorch's ``num_actors`` model). Optional; not wired in yet.

``ActorPoolProblem(problem, num_actors)`` is a ``motionlearn.haea.Problem`` whose
batched ``evaluate`` splits the genomes into contiguous chunks, one per actor,
and concatenates the answers in order. Every actor holds its own copy of the
problem (sent once through the object store), so a generation costs one round
trip per actor. Fitness is computed row by row, so the numbers are those of
``problem.evaluate`` on the whole batch and ``run_haea`` gives the same result.

Use it only when evaluating a generation costs much more than a few
milliseconds (``haea.evaluation = "simulate"``, large populations): with the
default ``"table"`` evaluation a whole generation takes microseconds and the
round trips would dominate. CPU accounting: the queue worker already runs one
run per CPU; actors that ask for CPUs (``num_cpus_per_actor``) need free ones,
so a run using a pool must be submitted with that many fewer runs in flight,
or the actors use ``num_cpus_per_actor=0`` (oversubscription).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import ray


@ray.remote(max_restarts=0)
class _Evaluator:
    def __init__(self, problem: Any) -> None:
        self.problem = problem

    def evaluate(self, genomes: np.ndarray) -> np.ndarray:
        return np.asarray(self.problem.evaluate(genomes), dtype=np.float64)


class ActorPoolProblem:
    """Wraps a picklable Problem; other attributes (``details``...) are the local copy's."""

    def __init__(self, problem: Any, num_actors: int, *, num_cpus_per_actor: float = 1.0,
                 min_chunk: int = 1) -> None:
        if num_actors < 1:
            raise ValueError("num_actors must be at least 1")
        self.problem = problem
        self.genome_length = problem.genome_length
        self.min_chunk = max(1, int(min_chunk))
        self.evaluations = 0
        problem_ref = ray.put(problem)
        self.actors = [_Evaluator.options(num_cpus=num_cpus_per_actor).remote(problem_ref)
                       for _ in range(num_actors)]

    def evaluate(self, genomes: np.ndarray) -> np.ndarray:
        g = np.ascontiguousarray(genomes)
        n = int(g.shape[0])
        if n == 0:
            return np.zeros(0, dtype=np.float64)
        parts = min(len(self.actors), max(1, n // self.min_chunk))
        chunks = np.array_split(g, parts)
        refs = [actor.evaluate.remote(chunk) for actor, chunk in zip(self.actors, chunks)]
        self.evaluations += n
        return np.concatenate(ray.get(refs))

    def __getattr__(self, name: str) -> Any:
        problem = self.__dict__.get("problem")
        if problem is None:
            raise AttributeError(name)
        return getattr(problem, name)

    def close(self) -> None:
        for actor in self.actors:
            ray.kill(actor)
        self.actors = []

    def __enter__(self) -> ActorPoolProblem:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
