"""The protocols by name: the built-in ones (MODEL.md section 5) and plug-ins.

A plug-in is an importable module that calls ``register(Protocol(...))`` when
imported (``tests/worker_protocols.py`` is the example). The modules listed in the
environment variable ``MOTIONLEARN_EXTRA_PROTOCOLS`` are imported when the registry is
first read (not when it is imported); ``load_plugins(modules)`` (``motionlearn.study.plugins``)
imports others, as the service does with its ``Settings.extra_protocols`` in the API,
the queue worker and every Ray task.

Nothing below the registry imports it (the protocol modules import only
``protocols.base``), so there is no import cycle through it.
"""

from __future__ import annotations

from collections.abc import Iterator, MutableMapping

from motionlearn.study.plugins import PLUGINS_ENV, load_plugins, plugin_modules  # noqa: F401 (re-exported)
from motionlearn.study.protocols.adaptive import ADAPTIVE_PROTOCOLS
from motionlearn.study.protocols.base import Protocol
from motionlearn.study.protocols.coherent import COHERENT_PROTOCOLS
from motionlearn.study.protocols.controller import CONTROLLER_PROTOCOLS
from motionlearn.study.protocols.haea import HAEA_PROTOCOLS
from motionlearn.study.protocols.learners import LEARNER_PROTOCOLS
from motionlearn.study.protocols.level0 import LEVEL0_PROTOCOLS
from motionlearn.study.protocols.nn import NN_PROTOCOLS
from motionlearn.study.protocols.noisy import NOISY_PROTOCOLS
from motionlearn.study.protocols.pose import POSE_PROTOCOLS
from motionlearn.study.protocols.sequence import SEQUENCE_PROTOCOLS
from motionlearn.core.paths import SpecError
from motionlearn.core.text import did_you_mean, short


class Registry(MutableMapping):
    """Protocols by name. Reading it first imports the plug-ins ``MOTIONLEARN_EXTRA_PROTOCOLS`` lists and this
    process has not imported yet (any process that reads the registry sees them: a Ray task, a pool's process),
    so that importing the registry never imports a plug-in that imports the registry back."""

    def __init__(self) -> None:
        self._protocols: dict[str, Protocol] = {}
        self._loading = False

    def _plugins(self) -> None:
        if not self._loading:
            self._loading = True
            try:
                load_plugins()
            finally:
                self._loading = False

    def __getitem__(self, name: str) -> Protocol:
        self._plugins()
        return self._protocols[name]

    def __setitem__(self, name: str, protocol: Protocol) -> None:
        self._protocols[name] = protocol

    def __delitem__(self, name: str) -> None:
        del self._protocols[name]

    def __iter__(self) -> Iterator[str]:
        self._plugins()
        return iter(list(self._protocols))

    def __len__(self) -> int:
        self._plugins()
        return len(self._protocols)

    def __contains__(self, name: object) -> bool:
        self._plugins()
        return name in self._protocols


PROTOCOLS = Registry()
"""Every registered protocol by name, built-ins first in MODEL.md's order."""


def register(protocol: Protocol) -> Protocol:
    PROTOCOLS[protocol.name] = protocol
    return protocol


def get_protocol(name: str) -> Protocol:
    """The protocol of that name; a SpecError on the field ``protocol`` for an unknown one."""
    try:
        return PROTOCOLS[name]
    except KeyError:
        hint = did_you_mean(str(name), list(PROTOCOLS), "`motionlearn protocols`")
        raise SpecError(
            "protocol", f"unknown protocol {short(name)!r}{hint}; known: {', '.join(sorted(PROTOCOLS))}"
        ) from None


for _protocol in (
    *LEVEL0_PROTOCOLS,
    *HAEA_PROTOCOLS,
    *NN_PROTOCOLS,
    *ADAPTIVE_PROTOCOLS,
    *NOISY_PROTOCOLS,
    *LEARNER_PROTOCOLS,
    *POSE_PROTOCOLS,
    *COHERENT_PROTOCOLS,
    *CONTROLLER_PROTOCOLS,
    *SEQUENCE_PROTOCOLS,
):
    register(_protocol)
