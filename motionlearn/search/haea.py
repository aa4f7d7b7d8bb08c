"""HAEA, Gomez's Hybrid Adaptive Evolutionary Algorithm (MODEL.md section 2), batched.

The searcher is kept apart from what it evaluates (EvoTorch's problem/searcher
split): ``run_haea`` only needs a ``Problem`` with ``genome_length`` and a
batched ``evaluate(genomes [P, L] uint8) -> fitness [P] float64`` (maximized).
Each generation makes exactly one ``evaluate`` call holding every offspring.

Reproducibility contract: the random draws, in this order, from the one
``np.random.Generator`` passed in.

Start of a run
  1. ``rng.integers(0, 2, size=(P, L), dtype=np.uint8)``: the initial population
     (skipped when ``initial_population`` is given).
  2. ``rng.random((P, 3))``: initial operator rates (then floored, normalized).

Every generation (all arrays are drawn for every individual, whatever operator
it picks, so the stream position never depends on the choices)
  1. ``delta = rng.random(P)``: learning rate of each individual.
  2. ``u_op = rng.random(P)``: roulette spin on each individual's rates.
  3. ``tournament = rng.integers(0, P, size=(P, 4))``: crossover mate candidates.
  4. ``cut = rng.integers(1, max(L, 2), size=P)``: crossover cut point.
  5. mutation: per-bit ``rng.random((P, L))`` (bit flips where < 1/L);
     single-bit ``rng.integers(0, L, size=P)`` (the bit to flip).
  6. ``transposition = rng.integers(0, L, size=(P, 2))``: segment ends.

Choices where MODEL.md is silent (each is documented as [assumption]):
- Operators are indexed 0 crossover, 1 mutation, 2 transposition; the roulette
  picks the first operator whose cumulative rate exceeds ``u_op * sum(rates)``.
- The tournament may draw the individual itself (with replacement from the
  whole population); ties go to the first-drawn candidate. A self-mate makes
  crossover produce copies of the parent.
- Crossover: child 1 = parent[:cut] + mate[cut:], child 2 = mate[:cut] +
  parent[cut:]; the better is kept, ties to child 1. With L == 1 there is no
  cut in 1..L-1: the cut is L, so the children are copies of parent and mate.
- Per-bit mutation may flip no bit (the offspring equals the parent: a tie, so
  it "replaces" the parent unchanged, and the operator is punished).
- Transposition: positions i, j uniform in 0..L-1 (possibly equal); the
  inclusive segment min..max is reversed.
- The additive rate update uses the same ``delta`` as U (it is a fresh U(0,1)
  per individual per generation, so the distribution is the library's).
- Rates are floored at ``RATE_FLOOR`` before each normalization. With delta in
  [0, 1) a punished rate stays positive in exact arithmetic, but repeated
  relative shrinking can underflow to 0 in long runs, after which the operator
  could never be picked again; the floor keeps every operator reachable. It
  binds only when one operator wins nearly every generation for ~70 generations
  or more (rivals then shrink by about e^-0.39 a generation); a converged
  population punishes every pick, which pushes rates back toward balance.
- History ``var`` is the population variance (ddof = 0).
- Offspring batch layout: row i = individual i's only (or first crossover)
  offspring, then the second crossover children in individual order.
"""

from __future__ import annotations

import enum
import typing
from dataclasses import dataclass

import numpy as np

from motionlearn.core.spec import HaeaSpec

N_OPERATORS = 3
CROSSOVER, MUTATION, TRANSPOSITION = 0, 1, 2
TOURNAMENT_SIZE = 4
RATE_FLOOR = 1e-12


class Problem(typing.Protocol):
    """What HAEA searches: binary genomes of fixed length, fitness maximized."""

    genome_length: int

    def evaluate(self, genomes: np.ndarray) -> np.ndarray:
        """uint8 0/1 array [P, L] -> float64 fitness [P]."""
        ...


class _UseSpec(enum.Enum):
    """Sentinel type: take f_min from the spec (None there means 'no f_min')."""

    USE_SPEC = "use spec"


USE_SPEC = _UseSpec.USE_SPEC


@dataclass
class HaeaResult:
    best_genome: np.ndarray  # uint8 [L]
    best_fitness: float
    generations: int  # generations performed (0 if the initial population already beat f_min)
    reached_f_min: bool
    evaluations: int  # genomes evaluated, initial population included
    history: dict[str, list[float]]  # "best", "mean", "var" per generation; index 0 = initial population
    population: np.ndarray  # final population uint8 [P, L]
    fitness: np.ndarray  # final fitness float64 [P]
    rates: np.ndarray  # final operator rates float64 [P, 3]


# ---------------------------------------------------------------- shared helpers


def _resolve(problem: Problem, spec: HaeaSpec, rng, initial_population, generations, f_min):
    """Validate inputs; return (L, P, generations, f_min, population or None)."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    length = int(problem.genome_length)
    if length < 1:
        raise ValueError(f"problem.genome_length = {length} must be at least 1")
    pop_size = int(spec.population)
    if pop_size < 2:
        raise ValueError(f"population = {pop_size} must be at least 2")
    n_gen = spec.generations if generations is None else int(generations)
    if n_gen < 0:
        raise ValueError(f"generations = {n_gen} must be non-negative")
    threshold = spec.f_min if f_min is USE_SPEC else f_min
    population = None
    if initial_population is not None:
        population = np.asarray(initial_population)
        if population.shape != (pop_size, length):
            raise ValueError(
                f"initial_population has shape {population.shape}; expected (population, genome_length) = "
                f"({pop_size}, {length})"
            )
        if not np.all((population == 0) | (population == 1)):
            raise ValueError("initial_population must hold only 0 and 1")
        population = population.astype(np.uint8, copy=True)
    return length, pop_size, n_gen, threshold, population


def _evaluate(problem: Problem, genomes: np.ndarray) -> np.ndarray:
    fitness = np.asarray(problem.evaluate(genomes), dtype=np.float64)
    if fitness.shape != (genomes.shape[0],):
        raise ValueError(f"problem.evaluate returned shape {fitness.shape}; expected ({genomes.shape[0]},)")
    if np.isnan(fitness).any():
        raise ValueError("problem.evaluate returned NaN fitness")
    return fitness


def _initial_rates(rng: np.random.Generator, pop_size: int) -> np.ndarray:
    rates = np.maximum(rng.random((pop_size, N_OPERATORS)), RATE_FLOOR)
    return rates / rates.sum(axis=1, keepdims=True)


def _record(history: dict[str, list[float]], fitness: np.ndarray) -> None:
    # The same arithmetic as np.mean / np.var (ddof = 0), without their wrapper overhead.
    mean = fitness.sum() / fitness.shape[0]
    deviation = fitness - mean
    history["best"].append(float(fitness.max()))
    history["mean"].append(float(mean))
    history["var"].append(float((deviation * deviation).sum() / fitness.shape[0]))


def _beats(best: float, threshold: float | None) -> bool:
    return threshold is not None and best > threshold


def _draws(rng: np.random.Generator, pop_size: int, length: int, single_bit: bool):
    """One generation's random numbers, in the documented order."""
    delta = rng.random(pop_size)
    u_op = rng.random(pop_size)
    tournament = rng.integers(0, pop_size, size=(pop_size, TOURNAMENT_SIZE))
    cut = rng.integers(1, max(length, 2), size=pop_size)
    if single_bit:
        mutation = rng.integers(0, length, size=pop_size)
    else:
        mutation = rng.random((pop_size, length))
    transposition = rng.integers(0, length, size=(pop_size, 2))
    return delta, u_op, tournament, cut, mutation, transposition


def _result(population, fitness, rates, history, n_done, threshold, evaluations) -> HaeaResult:
    best = int(np.argmax(fitness))
    return HaeaResult(
        best_genome=population[best].copy(),
        best_fitness=float(fitness[best]),
        generations=n_done,
        reached_f_min=_beats(float(fitness[best]), threshold),
        evaluations=evaluations,
        history=history,
        population=population,
        fitness=fitness,
        rates=rates,
    )


# ---------------------------------------------------------------- batched HAEA


def run_haea(
    problem: Problem,
    spec: HaeaSpec,
    rng: np.random.Generator,
    *,
    initial_population: np.ndarray | None = None,
    generations: int | None = None,
    f_min: float | None | _UseSpec = USE_SPEC,
) -> HaeaResult:
    """Run HAEA on ``problem``; vectorized across the population.

    ``generations`` overrides ``spec.generations`` (the seeded loop uses G / D);
    ``f_min`` overrides ``spec.f_min`` (None: run all generations).
    """
    length, pop_size, n_gen, threshold, population = _resolve(
        problem, spec, rng, initial_population, generations, f_min
    )
    single_bit = spec.mutation == "single-bit"
    additive = spec.rate_update == "additive"
    if population is None:
        population = rng.integers(0, 2, size=(pop_size, length), dtype=np.uint8)
    rates = _initial_rates(rng, pop_size)
    fitness = _evaluate(problem, population)
    evaluations = pop_size
    history: dict[str, list[float]] = {"best": [], "mean": [], "var": []}
    _record(history, fitness)

    rows = np.arange(pop_size)
    positions = np.arange(length)
    n_done = 0
    while n_done < n_gen and not _beats(history["best"][-1], threshold):
        delta, u_op, tournament, cut, mutation, transposition = _draws(rng, pop_size, length, single_bit)

        # Roulette: count the cumulative rates at or below the spin; clip guards rounding at the top.
        cumulative = np.cumsum(rates, axis=1)
        spin = u_op * cumulative[:, -1]
        op = np.minimum((cumulative <= spin[:, None]).sum(axis=1), N_OPERATORS - 1)

        # Every operator's offspring for every individual (cheap, and keeps the code branch-free).
        mate = tournament[rows, np.argmax(fitness[tournament], axis=1)]
        from_parent = positions[None, :] < cut[:, None]
        child1 = np.where(from_parent, population, population[mate])
        child2 = np.where(from_parent, population[mate], population)

        if single_bit:
            flips = positions[None, :] == mutation[:, None]
        else:
            flips = mutation < 1.0 / length
        mutant = population ^ flips.astype(np.uint8)

        lo = transposition.min(axis=1)[:, None]
        hi = transposition.max(axis=1)[:, None]
        inside = (positions[None, :] >= lo) & (positions[None, :] <= hi)
        source = np.where(inside, lo + hi - positions[None, :], positions[None, :])
        transposed = population[rows[:, None], source]

        first = np.where((op == CROSSOVER)[:, None], child1, np.where((op == MUTATION)[:, None], mutant, transposed))
        crossing = np.flatnonzero(op == CROSSOVER)
        batch = np.concatenate([first, child2[crossing]], axis=0)
        batch_fitness = _evaluate(problem, batch)
        evaluations += batch.shape[0]

        offspring = first
        offspring_fitness = batch_fitness[:pop_size].copy()
        second_fitness = batch_fitness[pop_size:]
        second_wins = second_fitness > offspring_fitness[crossing]  # ties: first child
        winners = crossing[second_wins]
        offspring[winners] = child2[winners]
        offspring_fitness[winners] = second_fitness[second_wins]

        # Rates: reward strict improvement over the parent, punish otherwise.
        improved = offspring_fitness > fitness
        rate = rates[rows, op]
        if additive:
            rate = np.where(improved, rate + (1.0 - rate) * delta, rate - rate * delta)
        else:
            rate = rate * np.where(improved, 1.0 + delta, 1.0 - delta)
        rates[rows, op] = rate
        rates = np.maximum(rates, RATE_FLOOR)
        rates = rates / rates.sum(axis=1, keepdims=True)

        # Survivor: the parent only if strictly better (ties: the offspring replaces).
        parent_survives = fitness > offspring_fitness
        population = np.where(parent_survives[:, None], population, offspring)
        fitness = np.where(parent_survives, fitness, offspring_fitness)

        n_done += 1
        _record(history, fitness)

    return _result(population, fitness, rates, history, n_done, threshold, evaluations)


# ---------------------------------------------------------------- reference loop


def run_haea_reference(
    problem: Problem,
    spec: HaeaSpec,
    rng: np.random.Generator,
    *,
    initial_population: np.ndarray | None = None,
    generations: int | None = None,
    f_min: float | None | _UseSpec = USE_SPEC,
) -> HaeaResult:
    """The same algorithm written as a plain per-individual loop, one evaluate call per individual.

    It consumes the same random arrays in the same order as ``run_haea`` and is
    the independent second implementation the tests compare against (and the
    baseline of ``bench/haea.py``). Not for production use: it is slow.
    """
    length, pop_size, n_gen, threshold, population = _resolve(
        problem, spec, rng, initial_population, generations, f_min
    )
    single_bit = spec.mutation == "single-bit"
    if population is None:
        population = rng.integers(0, 2, size=(pop_size, length), dtype=np.uint8)
    rates = _initial_rates(rng, pop_size)
    fitness = _evaluate(problem, population)
    evaluations = pop_size
    history: dict[str, list[float]] = {"best": [], "mean": [], "var": []}
    _record(history, fitness)

    n_done = 0
    while n_done < n_gen and not _beats(history["best"][-1], threshold):
        delta, u_op, tournament, cut, mutation, transposition = _draws(rng, pop_size, length, single_bit)
        new_population = population.copy()
        new_fitness = fitness.copy()
        new_rates = rates.copy()
        for i in range(pop_size):
            parent = population[i]
            my_rates = rates[i].copy()

            # Roulette wheel.
            spin = u_op[i] * my_rates.sum()
            op = N_OPERATORS - 1
            running = 0.0
            for k in range(N_OPERATORS):
                running += my_rates[k]
                if spin < running:
                    op = k
                    break

            if op == CROSSOVER:
                mate_index = tournament[i, 0]
                for candidate in tournament[i, 1:]:
                    if fitness[candidate] > fitness[mate_index]:
                        mate_index = candidate
                mate = population[mate_index]
                c = int(cut[i])
                kid1 = np.concatenate([parent[:c], mate[c:]])
                kid2 = np.concatenate([mate[:c], parent[c:]])
                kid_fitness = _evaluate(problem, np.stack([kid1, kid2]))
                evaluations += 2
                if kid_fitness[1] > kid_fitness[0]:
                    child, child_fitness = kid2, kid_fitness[1]
                else:
                    child, child_fitness = kid1, kid_fitness[0]
            else:
                child = parent.copy()
                if op == MUTATION:
                    for b in range(length):
                        flip = (b == mutation[i]) if single_bit else (mutation[i, b] < 1.0 / length)
                        if flip:
                            child[b] = 1 - child[b]
                else:
                    a, b = sorted(int(x) for x in transposition[i])
                    child[a : b + 1] = parent[a : b + 1][::-1]
                child_fitness = _evaluate(problem, child[None, :])[0]
                evaluations += 1

            r = my_rates[op]
            if child_fitness > fitness[i]:
                r = r + (1.0 - r) * delta[i] if spec.rate_update == "additive" else r * (1.0 + delta[i])
            else:
                r = r - r * delta[i] if spec.rate_update == "additive" else r * (1.0 - delta[i])
            my_rates[op] = r
            my_rates = np.maximum(my_rates, RATE_FLOOR)
            new_rates[i] = my_rates / my_rates.sum()

            if not fitness[i] > child_fitness:
                new_population[i] = child
                new_fitness[i] = child_fitness

        population, fitness, rates = new_population, new_fitness, new_rates
        n_done += 1
        _record(history, fitness)

    return _result(population, fitness, rates, history, n_done, threshold, evaluations)
