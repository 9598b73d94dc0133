"""Plugin discovery: built-ins and entry points through one hook, and the registration rules."""
from __future__ import annotations

import inspect

import pytest
from conftest import FakeEntryPoint
from suturekit.framework import hookspecs, registry
from suturekit.framework.plugin import Filter, Params


def test_entry_point_plugins_are_found_without_installing(fake_plugins):
    assert fake_plugins.get("filter", "invert").__module__ == "helpers.fakeplugins"
    assert fake_plugins.get("detector", "manual").name == "manual"  # built-ins load too
    assert "fixed-tip" in fake_plugins.names("detector")


def test_broken_entry_point_is_reported_not_fatal(monkeypatch):
    def boom():
        raise ImportError("no module named suturekit_broken")

    monkeypatch.setattr(registry, "_entry_points", lambda group: [FakeEntryPoint("broken", "suturekit_broken", boom)])
    reg = registry.build_registry()
    assert reg.broken == [("broken", "ImportError: no module named suturekit_broken")]
    assert "manual" in reg.names("detector")


def _filter_class(**attrs):
    def enhance(self, gray, polarity):
        return gray, gray

    return type("F", (Filter,), {"enhance": enhance, **attrs})


@pytest.mark.parametrize(
    "attrs, message",
    [
        ({"name": "Bad Name"}, "lower-case identifier"),
        ({}, "lower-case identifier"),
        ({"name": "ok", "Params": dict}, "'Params' must subclass"),
    ],
)
def test_registration_rules(attrs, message):
    reg = registry.Registry()
    with pytest.raises(registry.RegistrationError, match=message):
        reg.register(_filter_class(**attrs))


def test_not_a_plugin_and_abstract_and_duplicate():
    reg = registry.Registry()
    with pytest.raises(registry.RegistrationError, match="must subclass a kind base"):
        reg.register(object)
    with pytest.raises(registry.RegistrationError, match="abstract methods not implemented: enhance"):
        reg.register(type("G", (Filter,), {"name": "g"}))
    reg.register(_filter_class(name="dup"))
    with pytest.raises(registry.RegistrationError, match="registered twice"):
        reg.register(_filter_class(name="dup"))


def test_unknown_hook_implementation_is_rejected():
    class Stray:
        @hookspecs.hookimpl
        def suturekit_no_such_hook(self):
            pass

    with pytest.raises(Exception, match="suturekit_no_such_hook"):
        registry.build_registry(builtins=(), entry_points=False, extra=[Stray()])


def test_every_hook_is_documented():
    hooks = [n for n, f in inspect.getmembers(hookspecs, inspect.isfunction) if n.startswith("suturekit_")]
    assert hooks, "no hooks found"
    for name in hooks:
        doc = inspect.getdoc(getattr(hookspecs, name)) or ""
        assert len(doc) > 40, f"hook {name} is not documented"
        assert "register" in inspect.signature(getattr(hookspecs, name)).parameters


def test_builtin_plugins_all_import_and_register():
    reg = registry.build_registry(entry_points=False)
    assert len(reg.plugins) >= len(registry.BUILTIN_PLUGINS)
    for cls in reg.plugins.values():
        assert issubclass(cls.Params, Params)
        assert cls.Params.model_config.get("frozen") and cls.Params.model_config.get("extra") == "forbid"
        for fname, field in cls.Params.model_fields.items():
            assert field.description, f"{cls.kind} {cls.name}: parameter {fname} has no description"


def test_describe_params_lists_type_default_bounds():
    from helpers.fakeplugins import StraightTracer

    (row,) = registry.describe_params(StraightTracer.Params)
    assert row["name"] == "length_px" and row["default"] == 60.0 and row["bounds"] == {"gt": 1}
    assert row["type"] == "float" and "right of the tip" in row["description"]
