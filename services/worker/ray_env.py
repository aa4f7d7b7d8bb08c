"""The environment Ray reads when it is imported: arranged here, in one place, before any ``import ray``.

Ray fixes some of its behaviour when its C extension (``ray._raylet``) is loaded, from environment
variables, and every process it starts (GCS, raylet, workers) inherits this process's environment.
Setting them after ``import ray`` is too late: the client keeps the old value while the processes it
starts get the new one (the token-auth mismatch of a fresh machine). So ``services/worker/__init__.py``
calls :func:`prepare` before any module of the package imports Ray, and the commands call it again
with the address they were given (``--ray-address``) before they import the worker.

Two cases, by the Ray address (``RAY_ADDRESS``, or ``--ray-address``):

- **none: the embedded local cluster** that ``ray.init(address="local")`` starts for this process
  alone. ``RAY_AUTH_MODE=disabled`` (Ray's token authentication would need a token file shared by
  every process on the machine); ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, which makes Ray take
  127.0.0.1 as the node's address, so every socket of this unauthenticated cluster is on the
  loopback interface, out of reach of other machines; ``RAY_USAGE_STATS_ENABLED=0`` (no reports).
- **an address: a Ray cluster** started by someone else. Token authentication stays as Ray has it
  (on by default): the token reaches the queue worker as Ray reads it, from ``RAY_AUTH_TOKEN``, or the
  file ``RAY_AUTH_TOKEN_PATH`` names, or ``~/.ray/auth_token`` (``ray get-auth-token`` on the head
  prints it; docs/deploy.md). A cluster started with ``RAY_AUTH_MODE=disabled`` needs the same
  setting here. Only ``RAY_USAGE_STATS_ENABLED=0`` is set. (A head whose node address is 127.0.0.1,
  like the local cluster's, is joined with ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` as well: without it
  Ray replaces 127.0.0.1 in the address by the host's interface address. A head started by
  ``ray start`` without ``--node-ip-address`` is on that interface address, and this variable must
  then stay unset.)

A variable already in the environment is never overridden: the user's explicit choice wins.
"""

from __future__ import annotations

import os
import sys

LOCAL_ENV = {
    "RAY_AUTH_MODE": "disabled",
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",  # the node address: 127.0.0.1, not the host's interface
    "RAY_USAGE_STATS_ENABLED": "0",
}
"""What the embedded local cluster needs in the environment before Ray is imported."""

CLUSTER_ENV = {"RAY_USAGE_STATS_ENABLED": "0"}
"""What joining a cluster needs: nothing of authentication (Ray's token auth stays on)."""

TOKEN_VARIABLES = ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")

_applied: dict[str, str] = {}
"""The variables :func:`prepare` set itself (and may take back while Ray is not imported yet)."""


class RayEnvironmentError(RuntimeError):
    """Ray was imported before :func:`prepare` could arrange its environment."""


def wanted(address: str | None) -> dict[str, str]:
    """The variables for ``address``: a local cluster's, or a cluster's."""
    return dict(CLUSTER_ENV if address else LOCAL_ENV)


def prepare(address: str | None = None) -> dict[str, str]:
    """Arrange Ray's environment for ``address`` (default ``RAY_ADDRESS``; none: a local cluster).

    Returns the variables this module has set. Idempotent; a second call with another kind of address
    (``--ray-address`` after the package's own call) takes back what the first call set, as long as
    Ray is not imported yet. Raises :class:`RayEnvironmentError` when Ray is already imported with an
    environment other than the one wanted (the mode it loaded with cannot change any more).
    """
    if address is None:
        address = os.environ.get("RAY_ADDRESS") or None
    target = wanted(address)
    if "ray._raylet" in sys.modules:
        missing = {k: v for k, v in target.items() if k not in os.environ}
        stale = {k for k in _applied if k not in target and os.environ.get(k) == _applied[k]}
        if missing or stale:
            raise RayEnvironmentError(
                "ray was imported before services.worker.ray_env.prepare() arranged its environment "
                f"(missing {sorted(missing)}, stale {sorted(stale)}): import services.worker first"
            )
        return dict(_applied)
    for key, value in list(_applied.items()):
        if key not in target and os.environ.get(key) == value:
            del os.environ[key]
            del _applied[key]
    for key, value in target.items():
        if key not in os.environ:
            os.environ[key] = value
            _applied[key] = value
    return dict(_applied)


def auth_mode() -> str:
    """Ray's authentication mode as this process has it now (``disabled`` or ``token``); imports Ray."""
    from ray._raylet import AuthenticationMode, get_authentication_mode  # imports Ray: only once it is arranged

    return "token" if get_authentication_mode() == AuthenticationMode.TOKEN else "disabled"


def token_source() -> str | None:
    """Where Ray would read this process's token from (a variable or a file), or None: no token."""
    if os.environ.get("RAY_AUTH_TOKEN"):
        return "RAY_AUTH_TOKEN"
    path = os.environ.get("RAY_AUTH_TOKEN_PATH")
    if path:
        return f"RAY_AUTH_TOKEN_PATH={path}"
    default = os.path.join(os.path.expanduser("~"), ".ray", "auth_token")
    return default if os.path.isfile(default) else None


TOKEN_HELP = (
    "the Ray cluster at {address} requires Ray's token authentication ({detail}). Give this "
    "process the cluster's token: RAY_AUTH_TOKEN=<token>, or RAY_AUTH_TOKEN_PATH=<file>, or the file "
    "~/.ray/auth_token (`ray get-auth-token` on the head prints it); a cluster started with "
    "RAY_AUTH_MODE=disabled needs RAY_AUTH_MODE=disabled here too (docs/deploy.md)"
)
