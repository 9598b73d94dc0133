"""The whole plugin contract of suturekit (pluggy hooks, project name ``suturekit``).

A plugin package implements these hooks in a module and declares it under the entry-point group
``suturekit`` in its ``pyproject.toml``::

    [project.entry-points.suturekit]
    myfilters = "suturekit_myfilters"

Built-in plugins register through the very same hook (see `suturekit.framework.registry`).
"""
from __future__ import annotations

from collections.abc import Callable

import pluggy

PROJECT = "suturekit"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def suturekit_register_plugins(register: Callable[[type], None]) -> None:
    """Register plugin classes by calling ``register(PluginClass)`` once for each.

    Each class subclasses a kind base from `suturekit.framework.plugin` (``Detector``, ``Filter``,
    ``Solver``, ``Tracer`` or ``Matcher``) and sets ``name`` and ``Params``. A (kind, name) pair may
    be registered only once; a clash is reported with both plugins' modules.
    """
