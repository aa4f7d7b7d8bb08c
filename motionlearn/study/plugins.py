"""Plug-in protocols: modules that register protocols when imported, named in one environment variable.

``MOTIONLEARN_EXTRA_PROTOCOLS`` lists importable modules, comma or semicolon
separated; each calls ``motionlearn.study.protocols.register(Protocol(...))`` when
imported (``tests/worker_protocols.py`` is the example). ``plugin_modules`` is the
one parser of that list (the service's ``Settings.extra_protocols`` uses it too);
``load_plugins`` imports them. This module imports nothing of the protocols, so
reading the list costs nothing.
"""

from __future__ import annotations

import importlib
import os
import sys

PLUGINS_ENV = "MOTIONLEARN_EXTRA_PROTOCOLS"


def plugin_modules(value: str | None = None) -> tuple[str, ...]:
    """Module names in ``value`` (default: ``$MOTIONLEARN_EXTRA_PROTOCOLS``), comma or semicolon separated."""
    raw = os.environ.get(PLUGINS_ENV, "") if value is None else value
    return tuple(name.strip() for name in raw.replace(";", ",").split(",") if name.strip())


def load_plugins(modules: tuple[str, ...] | list[str] | None = None) -> None:
    """Import plug-in modules (default: ``plugin_modules()``); a module already imported is not imported again."""
    for name in plugin_modules() if modules is None else modules:
        if name not in sys.modules:
            importlib.import_module(name)
