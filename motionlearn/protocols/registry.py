"""The protocols by name: the built-in ones (MODEL.md section 5) and plug-ins.

A plug-in is an importable module that calls ``register(Protocol(...))`` when
imported (``tests/worker_protocols.py`` is the example). Plug-ins are loaded
explicitly with ``load_plugins(modules)`` (``motionlearn.plugins``): the local CLI
loads the modules listed in the environment variable ``MOTIONLEARN_EXTRA_PROTOCOLS``;
the service reads the same variable through its ``Settings.extra_protocols`` and loads
them in the API, the queue worker and every Ray task.

Nothing below the registry imports it (the protocol modules import only
``protocols.base``), so there is no import cycle through it.
"""

from __future__ import annotations

from motionlearn.plugins import PLUGINS_ENV, load_plugins, plugin_modules  # noqa: F401 (re-exported)
from motionlearn.protocols.base import Protocol
from motionlearn.protocols.haea import HAEA_PROTOCOLS
from motionlearn.protocols.level0 import LEVEL0_PROTOCOLS
from motionlearn.protocols.nn import NN_PROTOCOLS
from motionlearn.spec import SpecError

PROTOCOLS: dict[str, Protocol] = {}
"""Every registered protocol by name, built-ins first in MODEL.md's order."""


def register(protocol: Protocol) -> Protocol:
    PROTOCOLS[protocol.name] = protocol
    return protocol


def get_protocol(name: str) -> Protocol:
    """The protocol of that name; a SpecError on the field ``protocol`` for an unknown one."""
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise SpecError("protocol", f"unknown protocol {name!r}; known: {', '.join(sorted(PROTOCOLS))}") from None


for _protocol in (*LEVEL0_PROTOCOLS, *HAEA_PROTOCOLS, *NN_PROTOCOLS):
    register(_protocol)
