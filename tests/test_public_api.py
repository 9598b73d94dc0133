"""The package's public surface: what README and the package docstring tell a user to call."""
from __future__ import annotations

import json

import pytest
import suturekit


def test_run_pipeline_is_importable_from_the_package_and_runs_on_the_sample(tmp_path):
    from suturekit import run_pipeline

    out = run_pipeline("paper", out=tmp_path, rerun=False)
    written = json.loads((tmp_path / "result.json").read_text())
    assert written["length_mm"] == pytest.approx(out.result["length_mm"])
    assert 70.0 < out.result["length_mm"] < 90.0  # the sample thread is 80 mm long
    assert suturekit.run_pipeline is run_pipeline


def test_the_public_names_are_listed_and_unknown_ones_fail():
    for name in ("run_pipeline", "prepare_pipeline", "RunOutput", "UsageError", "ReconstructionError"):
        assert name in suturekit.__all__ and name in dir(suturekit)
        assert getattr(suturekit, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'franji'"):
        suturekit.franji  # noqa: B018
