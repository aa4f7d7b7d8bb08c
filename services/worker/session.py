"""The training processes in a session of their own, at the lowest autogroup priority.

With autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled`` = 1, the default of most desktop
and many server kernels), CFS first shares the CPUs between *sessions* (one autogroup per ``setsid``),
then between the processes of a session by their nice values. A process's nice orders it only against
processes of its own session. Ray's workers inherit the service's session (raylet forks them), so their
``worker_niceness`` ordered them behind the API only inside that session's share, and the session's share
was split between the API and the training on every CPU the training held.

So each local Ray worker process, as it starts (Ray's ``worker_process_setup_hook``,
``ray_runner.local_runtime_env``), calls ``os.setsid()`` and writes 19 to ``/proc/self/autogroup``: the
training is then a session whose weight is 15 against 1024 for any other session at nice 0 (the API's
included), whatever the number of its processes. Raising one's own autogroup nice needs no privilege. A
kernel without autogroups (no such file) keeps only the per-process nice (Ray's ``worker_niceness``).
Setting ``worker_session=false`` (``MOTIONLEARN_WORKER_SESSION``) leaves the workers in the service's
session, as before.
"""

from __future__ import annotations

import os
from pathlib import Path

AUTOGROUP = Path("/proc/self/autogroup")
LOWEST_AUTOGROUP_NICE = 19
HOOK = f"{__name__}.own_session"
"""What ``worker_process_setup_hook`` names (a module path: every local worker imports the project)."""


def own_session(nice: int = LOWEST_AUTOGROUP_NICE) -> None:
    """Make this process a session (and so an autogroup) of its own, at autogroup nice ``nice``. Never
    raises: a process that cannot (already a process group leader; no autogroups) trains as it is."""
    try:
        if os.getpgid(0) == os.getpid():  # raylet makes each worker a process group leader, which setsid()
            os.setpgid(0, os.getpgid(os.getppid()))  # refuses: first into the raylet's group (same session)
        os.setsid()  # a new session and group, whose id is this pid again (raylet's killpg still reaches it)
    except OSError:
        return  # still in the service's session: lowering that autogroup would lower the service too
    try:
        AUTOGROUP.write_text(f"{nice}\n")
    except OSError:
        pass


def where() -> tuple[int, str | None]:
    """(this process's session id, its autogroup line such as ``/autogroup-42 nice 19``; None without)."""
    try:
        autogroup: str | None = AUTOGROUP.read_text().strip()
    except OSError:
        autogroup = None
    return os.getsid(0), autogroup
