"""Named experiment protocols (MODEL.md section 5), by name.

Extra protocols can be plugged in: modules listed (comma-separated) in the
environment variable MOTIONLEARN_EXTRA_PROTOCOLS are imported and may add
entries to PROTOCOLS (``register``); the worker imports them too.
"""

from __future__ import annotations

import importlib
import os

from motionlearn.protocols.base import Protocol

PROTOCOLS: dict[str, Protocol] = {}


def register(protocol: Protocol) -> Protocol:
    PROTOCOLS[protocol.name] = protocol
    return protocol


def _load() -> None:
    from motionlearn.protocols import haea as _haea
    from motionlearn.protocols import level0 as _level0

    for p in (*_level0.LEVEL0_PROTOCOLS, *_haea.HAEA_PROTOCOLS):
        register(p)
    try:
        from motionlearn.protocols import nn as _nn
    except ModuleNotFoundError as exc:  # pragma: no cover - only while nn protocols are being written
        if exc.name != "motionlearn.protocols.nn":
            raise
    else:
        for p in _nn.NN_PROTOCOLS:
            register(p)


def load_extra_protocols() -> None:
    for name in filter(None, (s.strip() for s in os.environ.get("MOTIONLEARN_EXTRA_PROTOCOLS", "").split(","))):
        importlib.import_module(name)


_load()
load_extra_protocols()
