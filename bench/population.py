"""HAEA's population evaluation in the run's process against a pool of Ray actors (``services/worker/actor_pool``).

``python -m bench.population [--quick] [--address RAY_ADDRESS | --two-node]``: for the table and the simulate evaluators
(3 DOF, B 5, the source's movement), genomes evaluated per second by ``ReachProblem.evaluate`` in this process
and by ``PooledProblem`` on 1 and 2 actors, for populations (2P genomes a generation) from 12 to 768; and the
round trip of one evaluate call on an actor with a 2-genome batch (``ACTOR_ROUND_TRIP``'s measure). Without
``--address`` a local Ray of 2 CPUs starts (127.0.0.1, stopped at the end); with it, an existing cluster (e.g.
the 2-node loopback cluster of docs/deploy.md); with ``--two-node``, that cluster is started here (two ``ray
start --block`` nodes of 1 CPU on 127.0.0.3 and 127.0.0.4, token authentication on, their own temp dirs and
ports) and stopped at the end by its own PIDs. Every pooled answer is checked equal to the in-process one.
The break-even is where the pool's rate passes the process's.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import secrets
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from services.worker import ray_env

HEAD, NODE_B = "127.0.0.3", "127.0.0.4"
PORTS = {
    "head": [
        "--port=6391",
        "--dashboard-agent-listen-port=52411",
        "--metrics-export-port=52412",
        "--ray-client-server-port=20301",
    ],
    "node-b": ["--dashboard-agent-listen-port=52421", "--metrics-export-port=52422"],
}
"""docs/deploy.md's fixed ports: a host shared with other Ray clusters keeps theirs."""


@contextlib.contextmanager
def two_node_cluster(timeout: float = 120.0, handles: list | None = None):
    """Two 1-CPU Ray nodes on their own loopback addresses, token auth on (docs/deploy.md); yields the head's
    address with this process's environment set to join it, and stops both nodes by their PIDs at the end
    (SIGTERM to each ``ray start --block``, then its session's process group; never ``ray stop``). ``handles``
    receives the two ``ray start`` processes (head, node B), each the leader of its own session."""
    folder = Path(tempfile.mkdtemp(prefix="bench-2node-"))
    token = folder / "ray_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    env = {k: v for k, v in os.environ.items() if k not in ray_env.LOCAL_ENV}  # not the local cluster's settings
    env.update({"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0"})
    ray_bin = str(Path(sys.executable).with_name("ray"))
    address = f"{HEAD}:6391"
    nodes: list[subprocess.Popen] = []

    def start(name: str, args: list[str]) -> None:
        log = open(folder / f"{name}.log", "w")
        nodes.append(
            subprocess.Popen(
                [
                    ray_bin,
                    "start",
                    "--block",
                    "--num-cpus=1",
                    "--disable-usage-stats",
                    f"--temp-dir={folder / name}",
                    *args,
                    *PORTS[name],
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )
        )
        deadline = time.monotonic() + timeout
        while "Ray runtime started" not in (folder / f"{name}.log").read_text():
            if nodes[-1].poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"ray node {name} did not start: {(folder / f'{name}.log').read_text()[-2000:]}")
            time.sleep(0.5)

    try:
        start("head", ["--head", f"--node-ip-address={HEAD}", "--include-dashboard=false"])
        start("node-b", [f"--address={address}", f"--node-ip-address={NODE_B}"])
        if handles is not None:
            handles.extend(nodes)
        os.environ.update({"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token)})
        yield address
    finally:
        for node in reversed(nodes):
            with contextlib.suppress(ProcessLookupError):
                node.send_signal(signal.SIGTERM)
        for node in reversed(nodes):
            try:
                node.wait(30)
            except subprocess.TimeoutExpired:
                pass
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(node.pid, signal.SIGKILL)  # leftovers of that node's session only
        shutil.rmtree(folder, ignore_errors=True)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer populations and repeats")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--address", default=None, help="an existing Ray cluster (default: a local one)")
    where.add_argument("--two-node", action="store_true", help="start a 2-node loopback cluster here and use it")
    args = parser.parse_args(argv)
    if args.two_node:
        with two_node_cluster() as address:
            return measure(args.quick, address, two_node=True)
    return measure(args.quick, args.address)


def measure(quick: bool, address: str | None, two_node: bool = False) -> dict:
    """The table of the module doc on the cluster at ``address`` (None: a local Ray of 2 CPUs)."""
    ray_env.prepare(address)
    import ray

    from motionlearn.search.fitness import ReachProblem
    from motionlearn.core.spec import RunConfig
    from motionlearn.core.paths import apply_overrides
    from services.worker.actor_pool import ActorPool

    ray.init(address=address, num_cpus=None if address else 2, include_dashboard=False, log_to_driver=False)
    figures: dict = {"evaluators": {}, "cluster": "2-node loopback" if two_node else (address or "local")}
    print(f"cluster: {figures['cluster']}, nodes: {len(ray.nodes())}, CPUs: {ray.cluster_resources().get('CPU')}")
    try:
        pools = {n: ActorPool(n) for n in (1, 2)}
        figures["actor_nodes"] = {n: ray.get([a.node.remote() for a in pool.actors]) for n, pool in pools.items()}
        print(f"actors' nodes: {figures['actor_nodes']}")
        target = np.array([100.0, 60.0])
        probe = ReachProblem(RunConfig(), target)
        wrapped = pools[1].wrap(probe)
        small = np.zeros((2, probe.genome_length), dtype=np.uint8)
        wrapped.evaluate(small)  # warm: the actor has the problem
        trips = []
        for _ in range(5 if quick else 20):
            t = time.perf_counter()
            wrapped.evaluate(small)
            trips.append(time.perf_counter() - t)
        figures["round_trip_s"] = statistics.median(trips)
        print(f"round trip of one evaluate call (2 genomes, 1 actor): {figures['round_trip_s'] * 1e3:.2f} ms (median)")
        populations = (12, 96, 768) if quick else (12, 48, 96, 192, 384, 768)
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
                for name, fn in (
                    ("in-process", problem.evaluate),
                    ("1 actor", on[1].evaluate),
                    ("2 actors", on[2].evaluate),
                ):
                    assert np.array_equal(fn(genomes), expected), name  # the same numbers
                    times = []
                    for _ in range(2 if quick else 5):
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
