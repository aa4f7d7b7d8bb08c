"""How long a Ray cluster takes to notice a lost node (issue 28 item 7; docs/deploy.md).

The 2-node loopback cluster of docs/deploy.md (``bench.population.two_node_cluster``: 1-CPU nodes on 127.0.0.3
and 127.0.0.4, token authentication, own ports), a driver connected to it; then node B's whole session is
killed (SIGKILL to its process group: a machine losing power, no goodbye) and the driver polls every 0.1 s:

- ``dead_s``: until ``ray.nodes()`` reports node B not alive (the GCS's health check gave up on it);
- ``cpus_s``: until ``ray.cluster_resources()`` no longer counts its CPU (what the queue worker reads);
- the queue worker reads the cluster's CPUs at most every 10 s (``QueueWorker._refresh_capacity``), so it
  sees the loss within ``cpus_s`` + 10 s; a run on the lost node fails at once (its task's worker died) and is
  retried by its lease, independently of these.

Run: ``python -m bench.lost_node [--repeats N]`` (each repeat a new cluster in a process of its own, about 40 s).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import time

from bench.population import NODE_B, two_node_cluster
from services.worker import ray_env


def once(timeout: float = 120.0) -> dict:
    handles: list = []
    with two_node_cluster(handles=handles) as address:
        ray_env.prepare(address)
        import ray  # start-up time: Ray only when measured

        ray.init(address=address, include_dashboard=False, log_to_driver=False)
        try:
            deadline = time.monotonic() + timeout
            while sum(n["Alive"] for n in ray.nodes()) < 2 or ray.cluster_resources().get("CPU", 0) < 2:
                if time.monotonic() > deadline:
                    raise RuntimeError("the two nodes did not both join")
                time.sleep(0.2)
            os.killpg(handles[1].pid, signal.SIGKILL)  # node B's session: its raylet and workers
            start = time.monotonic()
            dead = cpus = None
            while dead is None or cpus is None:
                now = time.monotonic() - start
                if now > timeout:
                    raise RuntimeError(f"node B still counted after {timeout} s")
                if dead is None and not any(n["Alive"] for n in ray.nodes() if n["NodeManagerAddress"] == NODE_B):
                    dead = now
                if cpus is None and ray.cluster_resources().get("CPU", 0) < 2:
                    cpus = now
                time.sleep(0.1)
            return {"dead_s": dead, "cpus_s": cpus}
        finally:
            ray.shutdown()


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--once", action="store_true", help="one cluster in this process, its figures as JSON")
    args = parser.parse_args(argv)
    if args.once:
        row = once()
        print(json.dumps(row))
        return row
    rows = []
    for i in range(args.repeats):
        # a process per cluster: Ray reads its token once per process, and each cluster has a new one
        out = subprocess.run(
            [sys.executable, "-m", "bench.lost_node", "--once"], capture_output=True, text=True, check=True
        )
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(
            f"repeat {i + 1}: node B reported dead after {row['dead_s']:.1f} s, its CPU gone after "
            f"{row['cpus_s']:.1f} s"
        )
    figures = {
        "rows": rows,
        "dead_s_median": statistics.median(r["dead_s"] for r in rows),
        "cpus_s_median": statistics.median(r["cpus_s"] for r in rows),
        "load_average_1min": os.getloadavg()[0],
    }
    print(
        f"median: dead {figures['dead_s_median']:.1f} s, CPU gone {figures['cpus_s_median']:.1f} s; the queue "
        f"worker reads the CPUs every 10 s at most, so it notices within about {figures['cpus_s_median'] + 10:.0f} s "
        f"(load {figures['load_average_1min']:.1f})"
    )
    return figures


if __name__ == "__main__":
    main()
