"""HAEA's population evaluation in the run's process against a pool of Ray actors (``services/worker/actor_pool``).

``python -m bench.population [--quick] [--address RAY_ADDRESS]``: for the table and the simulate evaluators
(3 DOF, B 5, the source's movement), genomes evaluated per second by ``ReachProblem.evaluate`` in this process
and by ``PooledProblem`` on 1 and 2 actors, for populations (2P genomes a generation) from 12 to 768; and the
round trip of one evaluate call on an actor with a 2-genome batch (``ACTOR_ROUND_TRIP``'s measure). Without
``--address`` a local Ray of 2 CPUs starts (127.0.0.1, stopped at the end); with it, an existing cluster (e.g.
the 2-node loopback cluster of docs/deploy.md). Every pooled answer is checked equal to the in-process one.
The break-even is where the pool's rate passes the process's.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from services.worker import ray_env


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer populations and repeats")
    parser.add_argument("--address", default=None, help="an existing Ray cluster (default: a local one)")
    args = parser.parse_args(argv)
    ray_env.prepare(args.address)
    import ray

    from motionlearn.fitness import ReachProblem
    from motionlearn.spec import RunConfig, apply_overrides
    from services.worker.actor_pool import ActorPool

    ray.init(address=args.address, num_cpus=None if args.address else 2, include_dashboard=False,
             log_to_driver=False)
    figures: dict = {"evaluators": {}}
    try:
        pools = {n: ActorPool(n) for n in (1, 2)}
        target = np.array([100.0, 60.0])
        probe = ReachProblem(RunConfig(), target)
        wrapped = pools[1].wrap(probe)
        small = np.zeros((2, probe.genome_length), dtype=np.uint8)
        wrapped.evaluate(small)   # warm: the actor has the problem
        trips = []
        for _ in range(5 if args.quick else 20):
            t = time.perf_counter()
            wrapped.evaluate(small)
            trips.append(time.perf_counter() - t)
        figures["round_trip_s"] = statistics.median(trips)
        print(f"round trip of one evaluate call (2 genomes, 1 actor): {figures['round_trip_s'] * 1e3:.2f} ms (median)")
        populations = (12, 96, 768) if args.quick else (12, 48, 96, 192, 384, 768)
        for evaluation in ("table", "simulate"):
            cfg = apply_overrides(RunConfig(), {"haea.evaluation": evaluation})
            problem = ReachProblem(cfg, target)
            on = {n: pool.wrap(problem) for n, pool in pools.items()}
            rows = []
            print(f"\n{evaluation}: genomes per second (a generation of 2P genomes)")
            print(f"{'P':>6} {'in-process':>12} {'1 actor':>12} {'2 actors':>12}")
            for p in populations:
                genomes = np.random.default_rng(p).integers(0, 2, size=(2 * p, problem.genome_length), dtype=np.uint8)
                expected = problem.evaluate(genomes)
                rates = {}
                for name, fn in (("in-process", problem.evaluate), ("1 actor", on[1].evaluate),
                                 ("2 actors", on[2].evaluate)):
                    assert np.array_equal(fn(genomes), expected), name   # the same numbers
                    times = []
                    for _ in range(2 if args.quick else 5):
                        t = time.perf_counter()
                        fn(genomes)
                        times.append(time.perf_counter() - t)
                    rates[name] = len(genomes) / statistics.median(times)
                rows.append({"population": p, **rates})
                print(f"{p:>6} {rates['in-process']:>12.0f} {rates['1 actor']:>12.0f} {rates['2 actors']:>12.0f}")
            even = next((r["population"] for r in rows if r["2 actors"] > r["in-process"]), None)
            print(f"break-even (2 actors faster): P = {even}" if even else "2 actors never faster here")
            figures["evaluators"][evaluation] = {"rows": rows, "break_even_population": even}
        for pool in pools.values():
            pool.close()
    finally:
        ray.shutdown()
    return figures


if __name__ == "__main__":
    main()
