"""Named experiment protocols (MODEL.md section 5).

One file per family of protocols (``level0.py``, ``haea.py``, ``nn.py``), each
declaring its protocols whole (``base.Protocol``: run function, cells, metrics,
cost model, report family); ``registry.py`` holds them by name and loads plug-ins.
The registry's names are re-exported here.
"""

from motionlearn.study.protocols.registry import PROTOCOLS, get_protocol, load_plugins, plugin_modules, register

__all__ = ["PROTOCOLS", "get_protocol", "load_plugins", "plugin_modules", "register"]
