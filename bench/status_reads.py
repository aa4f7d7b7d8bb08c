"""What a status read costs the server: idle long-polls, and one GET /experiments/{id}.

Run: ``.venv/bin/python -m bench.status_reads``. Not a test. (a) N threads each long-poll an
unchanging experiment for 5 s (``store.wait_for_change``): the process's CPU share. (b) 2,000 GETs
of a haea-grid experiment (360 runs) through Starlette's TestClient, and 2,000 ``store.get_experiment``
calls: CPU ms per call. Temporary SQLite file, no Ray.
"""

from __future__ import annotations

import tempfile
import threading
import time

from motionlearn.study.experiment import plan
from motionlearn.core.spec import ExperimentSpec
from services.settings import Settings
from services.store import open_store


def main() -> dict:
    from fastapi.testclient import TestClient

    from services.api.app import create_app

    settings = Settings(data_dir=tempfile.mkdtemp(prefix="bench-status-"))
    store = open_store(settings.db_url, upgrade=True, poll_seconds=0.05)
    spec = ExperimentSpec(protocol="haea-grid", runs=30, seed=0)
    info, _ = store.create_experiment(spec, len(plan(spec)))
    figures: dict = {}
    for n in (10, 50):
        threads = [threading.Thread(target=store.wait_for_change, args=(info.id, info.version, 5.0)) for _ in range(n)]
        c0, w0 = time.process_time(), time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        figures[f"idle_waiters_{n}_core_share"] = (time.process_time() - c0) / (time.perf_counter() - w0)
        print(f"{n} idle long-polls for 5 s: {100 * figures[f'idle_waiters_{n}_core_share']:.1f} % of a core")
    with TestClient(create_app(settings, store=store)) as client:
        for _ in range(50):
            client.get(f"/experiments/{info.id}")
        c0 = time.process_time()
        for _ in range(2000):
            client.get(f"/experiments/{info.id}")
        figures["get_ms_cpu"] = (time.process_time() - c0) / 2
    c0 = time.process_time()
    for _ in range(2000):
        store.get_experiment(info.id)
    figures["store_get_experiment_ms_cpu"] = (time.process_time() - c0) / 2
    print(f"GET /experiments/{{id}}: {figures['get_ms_cpu']:.2f} ms CPU (TestClient, client included); "
          f"store.get_experiment: {figures['store_get_experiment_ms_cpu']:.3f} ms")
    store.close()
    return figures


if __name__ == "__main__":
    main()
