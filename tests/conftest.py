"""Shared test setup: `tests/` on sys.path so test modules can import `helpers`."""
from __future__ import annotations

import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

import pytest


class FakeEntryPoint:
    """Stands in for an installed package's ``[project.entry-points.suturekit]`` line."""

    def __init__(self, name: str, value: str, loader) -> None:
        self.name, self.value, self._loader = name, value, loader

    def load(self):
        return self._loader()


@pytest.fixture
def fake_plugins(monkeypatch):
    """Make the test plugins of `helpers.fakeplugins` installed, through a fake entry point."""
    import importlib

    from suturekit.framework import registry

    def eps(group: str):
        assert group == "suturekit"
        return [FakeEntryPoint("fakeplugins", "helpers.fakeplugins", lambda: importlib.import_module("helpers.fakeplugins"))]

    monkeypatch.setattr(registry, "_entry_points", eps)
    registry.default_registry.cache_clear()
    yield registry.default_registry()
    registry.default_registry.cache_clear()


@pytest.fixture
def fake_pipeline(tmp_path):
    from helpers.fakeplugins import PIPELINE_TOML

    path = tmp_path / "fake.toml"
    path.write_text(PIPELINE_TOML)
    return path


@pytest.fixture(scope="session")
def scene_set(tmp_path_factory):
    """Three synthetic scenes (light, dark, tissue; 1280x720) shared by the slower tests."""
    from suturekit.framework.synth import generate_dataset

    out = tmp_path_factory.mktemp("scenes")
    generate_dataset(out, 3, seed=11, scenarios=["light", "dark", "tissue"])
    return out
