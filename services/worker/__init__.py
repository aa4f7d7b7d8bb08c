"""The queue worker: leases runs from the store and executes each as one Ray task.

``QueueWorker(store, settings)`` (``run_forever``, ``run_until_idle``, ``start_in_thread``);
``motionlearn worker`` (services/cli/main.py) runs one. Imported lazily so that importing
``services.worker`` does not import Ray.

Importing the package arranges Ray's environment first (``ray_env.prepare``: the variables Ray
reads when it is imported, for a local cluster or the one ``RAY_ADDRESS`` names), so that every
module of the package imports Ray after it. Code that imports ``ray`` itself must import
``services.worker`` before.
"""

from __future__ import annotations

from typing import Any

from services.worker import ray_env

try:
    ray_env.prepare()
except ray_env.RayEnvironmentError:
    pass  # ray was imported first: ray_runner.connect() raises it again, where it matters

__all__ = ["QueueWorker"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from services.worker import queue_worker  # start-up time: Ray only when the worker is used

        return getattr(queue_worker, name)
    raise AttributeError(f"module 'services.worker' has no attribute {name!r}")
