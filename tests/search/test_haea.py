"""HAEA (MODEL.md section 2): batched run == per-individual reference, invariants,
termination, reproducibility, and search quality against exact optima."""

from __future__ import annotations

import numpy as np
import pytest

from motionlearn.search.haea import RATE_FLOOR, run_haea_reference, run_haea
from motionlearn.core.spec import HaeaSpec

MODES = [(m, u) for m in ("per-bit", "single-bit") for u in ("multiplicative", "additive")]


# ---------------------------------------------------------------- toy problems (exact arithmetic)


class OneMax:
    def __init__(self, length: int = 20):
        self.genome_length = length

    def evaluate(self, genomes):
        return genomes.sum(axis=1).astype(np.float64)


class Trap:
    """Deceptive trap of order 4: a block scores 4 if all ones, else 3 - ones."""

    def __init__(self, blocks: int = 3):
        self.genome_length = 4 * blocks

    def evaluate(self, genomes):
        ones = genomes.reshape(genomes.shape[0], -1, 4).sum(axis=2)
        return np.where(ones == 4, 4, 3 - ones).sum(axis=1).astype(np.float64)


def _as_int(genomes):
    weights = 1 << np.arange(genomes.shape[1] - 1, -1, -1)
    return genomes.astype(np.int64) @ weights


class Landscape:
    """A random table over all 2^L genomes: rugged, tie-free, exact whatever the batch."""

    def __init__(self, length: int = 12, seed: int = 7):
        self.genome_length = length
        self.table = np.random.default_rng(seed).random(2**length)

    def evaluate(self, genomes):
        return self.table[_as_int(genomes)]


class Quadratic:
    """Two 5-bit integers, fitness -(sum of squared distances to a target pair); optimum 0."""

    genome_length = 10

    def __init__(self, target=(21, 6)):
        self.target = np.asarray(target)

    def evaluate(self, genomes):
        values = np.stack([_as_int(genomes[:, :5]), _as_int(genomes[:, 5:])], axis=1)
        return -((values - self.target) ** 2).sum(axis=1).astype(np.float64)


class Counting:
    """Wraps a problem; counts evaluate calls and rows."""

    def __init__(self, inner):
        self.inner = inner
        self.genome_length = inner.genome_length
        self.calls = 0
        self.rows = 0

    def evaluate(self, genomes):
        self.calls += 1
        self.rows += genomes.shape[0]
        return self.inner.evaluate(genomes)


class EverImproving:
    """Each evaluated genome scores higher than every earlier one: every operator is always rewarded."""

    def __init__(self, length: int = 8):
        self.genome_length = length
        self.count = 0

    def evaluate(self, genomes):
        out = np.arange(self.count, self.count + genomes.shape[0], dtype=np.float64)
        self.count += genomes.shape[0]
        return out


def spec_of(**kw):
    kw.setdefault("f_min", None)
    return HaeaSpec(**kw)


def assert_same(a, b):
    assert a.generations == b.generations
    assert a.evaluations == b.evaluations
    assert a.reached_f_min == b.reached_f_min
    assert a.best_fitness == b.best_fitness
    np.testing.assert_array_equal(a.best_genome, b.best_genome)
    np.testing.assert_array_equal(a.population, b.population)
    np.testing.assert_array_equal(a.fitness, b.fitness)
    np.testing.assert_array_equal(a.rates, b.rates)  # bit-identical, not merely close
    assert a.history == b.history


# ---------------------------------------------------------------- batched == reference


@pytest.mark.parametrize("mutation,rate_update", MODES)
@pytest.mark.parametrize(
    "problem,pop,gens",
    [(Landscape(12), 10, 40), (Trap(3), 12, 30), (OneMax(20), 7, 25), (Quadratic(), 2, 60), (Landscape(1), 3, 20)],
    ids=["landscape12", "trap12", "onemax20", "quadratic-P2", "L1"],
)
def test_batched_equals_reference(problem, pop, gens, mutation, rate_update):
    spec = spec_of(population=pop, generations=gens, mutation=mutation, rate_update=rate_update)
    for seed in (0, 1, 2):
        a = run_haea(problem, spec, np.random.default_rng(seed))
        b = run_haea_reference(problem, spec, np.random.default_rng(seed))
        assert a.generations == gens
        assert_same(a, b)


@pytest.mark.parametrize("mutation,rate_update", MODES)
def test_batched_equals_reference_with_f_min_and_seeded_population(mutation, rate_update):
    problem = Landscape(12)
    spec = HaeaSpec(population=8, generations=50, f_min=0.995, mutation=mutation, rate_update=rate_update)
    seed_pop = np.zeros((8, 12), dtype=np.uint8)
    for seed in (3, 4):
        a = run_haea(problem, spec, np.random.default_rng(seed), initial_population=seed_pop)
        b = run_haea_reference(problem, spec, np.random.default_rng(seed), initial_population=seed_pop)
        assert_same(a, b)


@pytest.mark.parametrize("mutation", ["per-bit", "single-bit"])
def test_documented_draw_order(mutation):
    """Replays the random draws in the order haea.py's docstring documents and rebuilds one
    generation from them: pins which draw feeds which decision, and that nothing else is drawn."""
    problem, pop, length = Landscape(12), 8, 12
    spec = spec_of(population=pop, generations=1, mutation=mutation)
    changed_by = set()
    for seed in range(4):
        consumed = np.random.default_rng(seed)
        result = run_haea(problem, spec, consumed)

        rng = np.random.default_rng(seed)
        population = rng.integers(0, 2, size=(pop, length), dtype=np.uint8)
        rates = rng.random((pop, 3))
        rates /= rates.sum(axis=1, keepdims=True)
        fitness = problem.evaluate(population)
        delta = rng.random(pop)
        u_op = rng.random(pop)
        tournament = rng.integers(0, pop, size=(pop, 4))
        cut = rng.integers(1, length, size=pop)
        flips = rng.integers(0, length, size=pop) if mutation == "single-bit" else rng.random((pop, length))
        ends = rng.integers(0, length, size=(pop, 2))
        assert consumed.bit_generator.state == rng.bit_generator.state  # nothing else is drawn

        for i in range(pop):
            op = int(np.searchsorted(np.cumsum(rates[i]), u_op[i] * rates[i].sum(), side="right"))
            parent = population[i]
            if op == 0:
                mate = population[max(tournament[i], key=lambda j: (fitness[j], -list(tournament[i]).index(j)))]
                kids = [np.r_[parent[: cut[i]], mate[cut[i] :]], np.r_[mate[: cut[i]], parent[cut[i] :]]]
                kid_fit = problem.evaluate(np.stack(kids))
                child, child_fit = (kids[1], kid_fit[1]) if kid_fit[1] > kid_fit[0] else (kids[0], kid_fit[0])
            elif op == 1:
                mask = (np.arange(length) == flips[i]) if mutation == "single-bit" else flips[i] < 1 / length
                child = parent ^ mask.astype(np.uint8)
                child_fit = problem.evaluate(child[None])[0]
            else:
                a, b = sorted(ends[i])
                child = parent.copy()
                child[a : b + 1] = parent[a : b + 1][::-1]
                child_fit = problem.evaluate(child[None])[0]
            expected_rates = rates[i].copy()
            expected_rates[op] *= (1 + delta[i]) if child_fit > fitness[i] else (1 - delta[i])
            expected_rates /= expected_rates.sum()
            np.testing.assert_allclose(result.rates[i], expected_rates, rtol=0, atol=1e-15)
            np.testing.assert_array_equal(result.population[i], parent if fitness[i] > child_fit else child)
            if child_fit >= fitness[i] and not np.array_equal(child, parent):
                changed_by.add(op)
    assert changed_by == {0, 1, 2}, "every operator must have produced a surviving change"


def test_one_batched_evaluate_call_per_generation():
    problem = Counting(Landscape(12))
    spec = spec_of(population=10, generations=15)
    result = run_haea(problem, spec, np.random.default_rng(0))
    assert problem.calls == 1 + 15
    assert problem.rows == result.evaluations
    # Each individual contributes one offspring, two if it crossed over.
    assert 10 * 16 <= result.evaluations <= 10 + 2 * 10 * 15


# ---------------------------------------------------------------- invariants


@pytest.mark.parametrize("mutation,rate_update", MODES)
def test_invariants_every_generation(mutation, rate_update):
    """A run cut at k generations is the prefix of the full run (termination only truncates the
    random stream), so the runs with generations = 0..G expose every generation's state."""
    problem = Trap(3)
    spec = spec_of(population=9, generations=25, mutation=mutation, rate_update=rate_update)
    full = run_haea(problem, spec, np.random.default_rng(11))
    previous = None
    for k in range(26):
        state = run_haea(problem, spec, np.random.default_rng(11), generations=k)
        assert state.generations == k
        assert state.population.shape == (9, 12) and state.population.dtype == np.uint8
        assert state.fitness.shape == (9,)
        np.testing.assert_array_equal(state.fitness, problem.evaluate(state.population))
        assert np.all(state.rates >= 0)
        assert np.all(np.abs(state.rates.sum(axis=1) - 1.0) <= 1e-12)
        assert state.history["best"] == full.history["best"][: k + 1]
        assert state.history["mean"][-1] == pytest.approx(np.mean(state.fitness), abs=0)
        assert state.history["var"][-1] == pytest.approx(np.var(state.fitness), abs=0)
        if previous is not None:
            assert np.all(state.fitness >= previous.fitness), "a slot's fitness decreased"
        previous = state
    assert_same(previous, full)


def test_history_best_never_decreases():
    result = run_haea(Landscape(12), spec_of(population=6, generations=60), np.random.default_rng(5))
    best = np.array(result.history["best"])
    assert np.all(np.diff(best) >= 0)
    assert best[-1] == result.best_fitness == result.fitness.max()


@pytest.mark.parametrize("rate_update", ["multiplicative", "additive"])
def test_rate_floor_keeps_every_operator_reachable(rate_update, monkeypatch):
    """When every operator is always rewarded, the winner's rivals shrink geometrically
    (about e^-0.39 a generation): without the floor they would reach ~1e-50 here."""
    spec = spec_of(population=4, generations=300, rate_update=rate_update)
    result = run_haea(EverImproving(), spec, np.random.default_rng(0))
    assert np.all(np.isfinite(result.rates))
    assert RATE_FLOOR == 1e-12  # the documented value
    assert result.rates.min() >= 1e-12 / 2.5  # floor / (largest pre-normalization sum)
    assert result.rates.min() < 1e-6  # the floor was actually reached
    assert np.all(np.abs(result.rates.sum(axis=1) - 1.0) <= 1e-12)


def test_rate_adaptation_direction():
    """Reward concentrates the rates (always rewarded: the richest operator is picked most and
    grows, so one operator takes over); punishment spreads them (a flat problem punishes every
    pick, which pushes rates back toward balance). A swapped reward/punish fails both."""
    always = run_haea(EverImproving(), spec_of(population=20, generations=200), np.random.default_rng(1))
    assert np.median(always.rates.max(axis=1)) > 0.999  # measured 1 - 1e-12
    flat = type("Flat", (), {"genome_length": 10, "evaluate": lambda self, g: np.zeros(g.shape[0])})()
    never = run_haea(flat, spec_of(population=20, generations=200), np.random.default_rng(1))
    assert np.median(never.rates.max(axis=1)) < 0.8  # measured 0.53..0.63 over 10 seeds


# ---------------------------------------------------------------- reproducibility


def test_same_seed_same_result_different_seed_different_result():
    spec = spec_of(population=10, generations=30)
    a = run_haea(Landscape(12), spec, np.random.default_rng(42))
    b = run_haea(Landscape(12), spec, np.random.default_rng(42))
    c = run_haea(Landscape(12), spec, np.random.default_rng(43))
    assert_same(a, b)
    assert not np.array_equal(a.rates, c.rates)
    assert not np.array_equal(a.population, c.population)


# ---------------------------------------------------------------- termination


def test_f_min_stops_early_and_history_matches():
    spec = HaeaSpec(population=10, generations=100, f_min=17.5)
    for seed in range(5):
        result = run_haea(OneMax(20), spec, np.random.default_rng(seed))
        assert result.reached_f_min
        assert 0 < result.generations < 100
        for key in ("best", "mean", "var"):
            assert len(result.history[key]) == result.generations + 1
        assert result.history["best"][-1] > 17.5
        assert all(b <= 17.5 for b in result.history["best"][:-1])


def test_f_min_met_by_initial_population():
    problem = Counting(OneMax(20))
    result = run_haea(problem, HaeaSpec(population=10, generations=50, f_min=-1.0), np.random.default_rng(0))
    assert result.generations == 0 and result.reached_f_min
    assert result.evaluations == 10 and problem.calls == 1
    assert len(result.history["best"]) == 1


def test_f_min_none_runs_all_generations():
    spec = HaeaSpec(population=10, generations=40, f_min=-1.0)
    result = run_haea(OneMax(20), spec, np.random.default_rng(0), f_min=None)
    assert result.generations == 40 and len(result.history["best"]) == 41
    assert result.reached_f_min is False
    # The spec's null f_min means the same.
    result = run_haea(OneMax(20), spec_of(population=10, generations=40), np.random.default_rng(0))
    assert result.generations == 40 and not result.reached_f_min


def test_f_min_is_strict_and_taken_from_spec_by_default():
    problem = OneMax(6)
    # The optimum is 6: f_min = 6 can never be exceeded, so the run uses every generation.
    result = run_haea(problem, HaeaSpec(population=6, generations=30, f_min=6.0), np.random.default_rng(0))
    assert result.generations == 30 and not result.reached_f_min and result.best_fitness == 6.0
    result = run_haea(problem, HaeaSpec(population=6, generations=30, f_min=6.0), np.random.default_rng(0), f_min=5.5)
    assert result.reached_f_min and result.generations < 30


def test_generations_override():
    spec = spec_of(population=8, generations=20)
    for gens in (0, 1, 5):
        result = run_haea(OneMax(30), spec, np.random.default_rng(0), generations=gens)
        assert result.generations == gens and len(result.history["best"]) == gens + 1
    # generations=0 just evaluates the population given.
    seeded = np.ones((8, 30), dtype=np.uint8)
    result = run_haea(OneMax(30), spec, np.random.default_rng(0), initial_population=seeded, generations=0)
    np.testing.assert_array_equal(result.population, seeded)
    assert result.best_fitness == 30.0


def test_input_validation():
    spec = spec_of(population=4, generations=3)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="shape"):
        run_haea(OneMax(5), spec, rng, initial_population=np.zeros((3, 5), dtype=np.uint8))
    with pytest.raises(ValueError, match="0 and 1"):
        run_haea(OneMax(5), spec, rng, initial_population=np.full((4, 5), 2, dtype=np.uint8))
    with pytest.raises(ValueError, match="non-negative"):
        run_haea(OneMax(5), spec, rng, generations=-1)
    nan = type("Nan", (), {"genome_length": 3, "evaluate": lambda self, g: np.full(g.shape[0], np.nan)})()
    with pytest.raises(ValueError, match="NaN"):
        run_haea(nan, spec, rng)
    short = type("Short", (), {"genome_length": 3, "evaluate": lambda self, g: np.zeros(1)})()
    with pytest.raises(ValueError, match="shape"):
        run_haea(short, spec, rng)


def test_degenerate_length_one_and_population_two():
    """L = 1: crossover's children are copies of parent and mate; HAEA still finds the 1."""
    for mutation in ("per-bit", "single-bit"):
        spec = spec_of(population=2, generations=30, mutation=mutation)
        hits = sum(run_haea(OneMax(1), spec, np.random.default_rng(s)).best_fitness == 1.0 for s in range(20))
        assert hits == 20


# ---------------------------------------------------------------- search quality on toys


@pytest.mark.parametrize("mutation", ["per-bit", "single-bit"])
def test_onemax_reaches_optimum(mutation):
    """OneMax L=20, P=10, G=30 (~500 evaluations): measured 100/100 seeds need at most 28
    generations with G=40, median ~16. Random search with this budget hits 2^-20 odds."""
    spec = spec_of(population=10, generations=30, mutation=mutation)
    hits = sum(run_haea(OneMax(20), spec, np.random.default_rng(s)).best_fitness == 20 for s in range(20))
    assert hits >= 17


def test_quadratic_finds_exact_optimum():
    spec = spec_of(population=10, generations=40)
    hits = sum(run_haea(Quadratic(), spec, np.random.default_rng(s)).best_fitness == 0.0 for s in range(20))
    assert hits >= 16


# ---------------------------------------------------------------- against the exhaustive optimum of the reach problem
#
# Measured (see the report of this module's author; seeds fixed below): on the B = 5 reach
# landscapes HAEA's population collapses onto one genome within ~10-20 generations and then sits
# on a 1-bit-flip local optimum (there are ~20 of them among 2^10 genomes for 2 DOF, ~60-350 among
# 2^15 for 3 DOF). So with P=20, G=100 it is close to, but no better than, random search with the
# same budget (which for 2 DOF covers the whole grid); HAEA's advantage shows at small budgets.


def _all_genomes(length):
    return ((np.arange(2**length)[:, None] >> np.arange(length - 1, -1, -1)) & 1).astype(np.uint8)


def _reach_runs(joints, population, generations, n_targets, n_seeds, target_seed):
    """Per run: gap to the exhaustive optimum, whether the answer is a 1-flip local optimum, and the
    gap of random search with the same number of evaluations."""
    from motionlearn.arm.kinematics import Arm
    from motionlearn.search.fitness import ReachProblem
    from motionlearn.core.spec import RobotSpec, RunConfig
    from motionlearn.arm.targets import sample_targets

    cfg = RunConfig(robot=RobotSpec(joints=joints), haea=HaeaSpec(bits=5))
    targets = sample_targets(np.random.default_rng(target_seed), n_targets, Arm.from_spec(cfg.robot), cfg.targets)
    spec = HaeaSpec(population=population, generations=generations, bits=5, f_min=None)
    gaps, local, random_gaps = [], [], []
    for t, target in enumerate(targets):
        problem = ReachProblem(cfg, target)
        length = problem.genome_length
        grid_fitness = problem.evaluate(_all_genomes(length))
        optimum = grid_fitness.max()
        codes = np.arange(2**length)
        neighbours = codes[:, None] ^ (1 << np.arange(length))[None, :]
        is_local = grid_fitness[neighbours].max(axis=1) <= grid_fitness
        weights = 1 << np.arange(length - 1, -1, -1)
        for s in range(n_seeds):
            result = run_haea(problem, spec, np.random.default_rng([t, s]))
            assert result.best_fitness == grid_fitness[int(result.best_genome.astype(np.int64) @ weights)]
            gaps.append(optimum - result.best_fitness)
            local.append(is_local[int(result.best_genome.astype(np.int64) @ weights)])
            sample = np.random.default_rng([t, s, 1]).integers(0, 2**length, result.evaluations)
            random_gaps.append(optimum - grid_fitness[sample].max())
    return np.array(gaps), np.array(local), np.array(random_gaps)


@pytest.mark.parametrize("joints", [2, 3])
def test_reach_p20_g100_near_exhaustive_optimum(joints):
    """P=20, G=100, 5 targets x 4 seeds. Measured (5 sets of 6 targets x 5 seeds): gap <= 0.05 in 90-100 % of runs,
    max gap 0.045-0.13, answer a 1-flip local optimum in 97-100 %. A run that never improves on its
    initial population, or that loses its best, fails; random search of this budget would pass
    (it is as good here), which is why the next test exists."""
    gaps, local, _ = _reach_runs(joints, 20, 100, n_targets=5, n_seeds=4, target_seed=1000)
    assert np.all(gaps >= 0)
    assert np.mean(gaps <= 0.05) >= 0.85
    assert gaps.max() <= 0.2
    assert np.mean(local) >= 0.9


def test_reach_3dof_haea_beats_random_search_at_small_budget():
    """3 DOF, P=12, G=20 (the haea-robots budget, ~350 evaluations of 32768), 20 targets x 10 seeds.

    Measured on 3 target sets, correct HAEA: gap <= 0.05 in 80 %, median gap / random search's
    median gap 0.68-0.71, (HAEA better) - (random better) = +0.23..+0.41. Broken variants measured on
    the same sets: random search 0.57-0.61 / 0.99-1.02 / -0.05..+0.02; no survivor selection
    0.65-0.70 / 0.82-0.88 / +0.04..+0.14; crossover keeping the worse child 0.47 / 1.13-1.22 /
    negative; no bit mutation 0.68-0.69 / 0.82-0.89 / +0.02..+0.15; tournament picking the worst
    0.65-0.72 / 0.81-0.89 / +0.06..+0.14. (Swapping reward and punishment is not caught here: on this
    landscape it does as well; test_rate_adaptation_direction catches it.)"""
    gaps, _, random_gaps = _reach_runs(3, 12, 20, n_targets=20, n_seeds=10, target_seed=2000)
    assert np.mean(gaps <= 0.05) >= 0.75
    assert np.median(gaps) <= 0.78 * np.median(random_gaps)
    assert np.mean(gaps < random_gaps) - np.mean(gaps > random_gaps) >= 0.18
