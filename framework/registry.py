"""Finding plugins: pluggy collects them, a small registry keyed by (kind, name) selects them.

Built-ins register through the same hook as third-party packages (`BUILTIN_PLUGINS`), then every
module named under the entry-point group ``suturekit`` is loaded, then pluggy's ``check_pending``
makes sure no module implements a hook that does not exist.
"""
from __future__ import annotations

import importlib
import logging
import re
import types
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import lru_cache
from importlib.metadata import entry_points as _entry_points
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import pluggy

from . import hookspecs
from .plugin import KIND_BASES, KINDS, Params, Plugin

log = logging.getLogger(__name__)

#: Modules of the plugins that ship with suturekit, registered through `hookspecs`.
BUILTIN_PLUGINS: tuple[str, ...] = (
    "suturekit.plugins.detectors.manual",
    "suturekit.plugins.detectors.lstm",
    "suturekit.plugins.filters.frangi",
    "suturekit.plugins.filters.sato",
    "suturekit.plugins.solvers.fmm",
    "suturekit.plugins.solvers.mfmm",
    "suturekit.plugins.tracers.front_back",
    "suturekit.plugins.tracers.geodesic",
    "suturekit.plugins.matchers.row_equal",
    "suturekit.plugins.matchers.interpolated",
)

_NAME = re.compile(r"^[a-z][a-z0-9_-]*$")


class RegistrationError(TypeError):
    """A plugin class does not honour the plugin contract."""


@dataclass
class Registry:
    """Plugins by (kind, name)."""

    plugins: dict[tuple[str, str], type[Plugin]] = field(default_factory=dict)
    #: entry points that failed to load: (name, one-line reason)
    broken: list[tuple[str, str]] = field(default_factory=list)

    def register(self, cls: Any) -> None:
        """Add one plugin class; check it honours the contract of its kind."""
        where = f"{getattr(cls, '__module__', '?')}.{getattr(cls, '__qualname__', cls)}"
        if not isinstance(cls, type) or not issubclass(cls, Plugin):
            raise RegistrationError(f"{where}: a plugin must subclass a kind base of suturekit.framework.plugin")
        kind = getattr(cls, "kind", None)
        if kind not in KIND_BASES or not issubclass(cls, KIND_BASES[kind]):
            raise RegistrationError(f"{where}: unknown kind {kind!r} (kinds: {', '.join(KINDS)})")
        name = cls.__dict__.get("name")
        if not isinstance(name, str) or not _NAME.match(name):
            raise RegistrationError(f"{where}: 'name' must be a lower-case identifier like 'my-filter' (got {name!r})")
        params = getattr(cls, "Params", None)
        if not (isinstance(params, type) and issubclass(params, Params)):
            raise RegistrationError(f"{where}: 'Params' must subclass suturekit.framework.plugin.Params")
        if getattr(cls, "__abstractmethods__", None):
            missing = ", ".join(sorted(cls.__abstractmethods__))
            raise RegistrationError(f"{where}: abstract methods not implemented: {missing}")
        key = (kind, name)
        if key in self.plugins and self.plugins[key] is not cls:
            other = self.plugins[key]
            raise RegistrationError(
                f"{kind} plugin {name!r} registered twice: {other.__module__}.{other.__qualname__} and {where}"
            )
        self.plugins[key] = cls

    def get(self, kind: str, name: str) -> type[Plugin]:
        return self.plugins[(kind, name)]

    def names(self, kind: str) -> list[str]:
        return sorted(n for k, n in self.plugins if k == kind)

    def kinds_of(self, name: str) -> list[str]:
        return [k for k in KINDS if (k, name) in self.plugins]

    def all_names(self) -> list[str]:
        return sorted({n for _, n in self.plugins})

    def by_kind(self) -> dict[str, list[type[Plugin]]]:
        return {k: [self.plugins[(k, n)] for n in self.names(k)] for k in KINDS}


def plugin_manager() -> pluggy.PluginManager:
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    return pm


def build_registry(
    *, builtins: Iterable[str] | None = None, entry_points: bool = True, extra: Iterable[object] = ()
) -> Registry:
    """Collect plugins: built-in modules, the ``suturekit`` entry points, then ``extra`` objects
    (modules or classes with a ``suturekit_register_plugins`` hook implementation, for tests and
    for registering plugins from your own code)."""
    pm = plugin_manager()
    for module_name in BUILTIN_PLUGINS if builtins is None else builtins:
        pm.register(importlib.import_module(module_name), name=module_name)
    registry = Registry()
    if entry_points:
        _load_entry_points(pm, registry)
    for obj in extra:
        pm.register(obj)
    pm.check_pending()
    pm.hook.suturekit_register_plugins(register=registry.register)
    return registry


def _load_entry_points(pm: pluggy.PluginManager, registry: Registry) -> None:
    """Like ``pm.load_setuptools_entrypoints`` but a broken third-party plugin is reported and
    skipped instead of stopping every run."""
    for ep in _entry_points(group=hookspecs.PROJECT):
        if pm.get_plugin(ep.name) or pm.is_blocked(ep.name):
            continue
        try:
            pm.register(ep.load(), name=ep.name)
        except Exception as exc:  # a third party's bug must not break the built-ins
            reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
            registry.broken.append((ep.name, reason))
            log.warning("plugin entry point %r (%s) failed to load: %s", ep.name, ep.value, reason)


@lru_cache(maxsize=1)
def default_registry() -> Registry:
    """The registry of every installed plugin (built once per process)."""
    return build_registry()


def _type_name(annotation: Any) -> str:
    """A readable type: ``tuple[float, ...]``, ``'dark' | 'bright'``, ``float | None``."""
    origin, args = get_origin(annotation), get_args(annotation)
    if origin is Annotated:
        return _type_name(args[0])
    if origin is Literal:
        return " | ".join(repr(a) for a in args)
    if origin in (Union, types.UnionType):
        return " | ".join(_type_name(a) for a in args)
    if annotation is type(None):
        return "None"
    if origin is not None:
        inner = ", ".join("..." if a is Ellipsis else _type_name(a) for a in args)
        return f"{getattr(origin, '__name__', str(origin))}[{inner}]"
    return getattr(annotation, "__name__", str(annotation))


def describe_params(params_cls: type[Params]) -> list[dict[str, Any]]:
    """Each parameter's name, type, default, bounds and description (for ``suturekit plugins``)."""
    rows = []
    for fname, finfo in params_cls.model_fields.items():
        bounds = {}
        for meta in finfo.metadata:
            for attr in ("gt", "ge", "lt", "le", "min_length", "max_length"):
                value = getattr(meta, attr, None)
                if value is not None:
                    bounds[attr] = value
        type_name = _type_name(finfo.annotation)
        default = finfo.default
        if isinstance(default, tuple):
            default = list(default)
        rows.append(
            {"name": fname, "type": type_name, "default": default, "bounds": bounds, "description": finfo.description or ""}
        )
    return rows
