"""The queue worker: leases runs from the store and executes each as one Ray task.

``QueueWorker(store, settings)`` (``run_forever``, ``run_until_idle``, ``start_in_thread``)
and ``main`` (``python -m services.worker``). Imported lazily so that importing
``services.worker`` does not import Ray.
"""

from __future__ import annotations

from typing import Any

__all__ = ["QueueWorker", "main"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from services.worker import queue_worker

        return getattr(queue_worker, name)
    raise AttributeError(f"module 'services.worker' has no attribute {name!r}")
