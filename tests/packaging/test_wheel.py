"""The built wheel holds every subpackage, the pipelines, the package data and the extension."""
from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-q", "-w", str(out)],
        check=True, capture_output=True, text=True,
    )
    (path,) = out.glob("suturekit-*.whl")
    return zipfile.ZipFile(path)


def _expected_packages() -> list[str]:
    found = ["suturekit"]
    for name, folder in (("suturekit.framework", "framework"), ("suturekit.plugins", "plugins"), ("suturekit.pipelines", "pipelines"), ("suturekit.data", "data")):
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            found.append(".".join([name, *rel.parts]) if rel.parts else name)
    return found


def test_every_subpackage_is_shipped(wheel):
    names = set(wheel.namelist())
    for package in _expected_packages():
        init = package.replace(".", "/") + "/__init__.py"
        assert init in names, f"{package} missing from the wheel"
    assert not any(n.startswith(("framework/", "plugins/", "tests/")) for n in names), "repo folders leaked as top-level packages"


def test_pipelines_and_data_are_shipped(wheel):
    names = set(wheel.namelist())
    for toml in (ROOT / "pipelines").glob("*.toml"):
        assert f"suturekit/pipelines/{toml.name}" in names
    for f in (ROOT / "data" / "sample").glob("*"):
        if f.is_file():
            assert f"suturekit/data/sample/{f.name}" in names
    for model in ROOT.glob("plugins/**/*.onnx"):
        assert "suturekit/" + str(model.relative_to(ROOT)).replace("\\", "/") in names


def test_native_extensions_are_compiled_in(wheel):
    names = wheel.namelist()
    for source in ROOT.glob("plugins/**/*.cpp"):
        stem = str(source.relative_to(ROOT).with_suffix("")).replace("\\", "/")
        assert any(n.startswith(f"suturekit/{stem}.") and n.endswith((".so", ".pyd")) for n in names), f"{stem} not compiled"
