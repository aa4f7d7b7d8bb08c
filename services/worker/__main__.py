"""``python -m services.worker``: the queue worker (see services.worker.queue_worker)."""

import sys

from services.worker.queue_worker import main

sys.exit(main())
