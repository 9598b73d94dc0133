"""Pipeline validation: every problem reported at once, each with where, what and what instead."""
from __future__ import annotations

import pytest
import tomllib
from helpers.fakeplugins import PIPELINE_TOML
from suturekit.framework.errors import ConfigError, UsageError
from suturekit.framework.pipeline import (
    apply_overrides,
    load_pipeline,
    parse_value,
    validate_pipeline,
)


def _data(**changes):
    data = tomllib.loads(PIPELINE_TOML)
    for dotted, value in changes.items():
        node = data
        *parents, last = dotted.split("__")
        for p in parents:
            node = node.setdefault(p, {})
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
    return data


def _errors(data, fake_plugins):
    with pytest.raises(ConfigError) as info:
        validate_pipeline(data, source="p.toml", registry=fake_plugins)
    return info.value.errors


def test_valid_pipeline_resolves_default_wiring(fake_plugins):
    p = validate_pipeline(_data(), registry=fake_plugins)
    assert p.order.index("detect") < p.order.index("arrival") < p.order.index("trace") < p.order.index("match")
    assert str(p.stages["arrival"].inputs["potential"]) == "enhance.potential"
    assert str(p.stages["arrival"].inputs["source"]) == "detect.tip"
    assert str(p.stages["enhance"].inputs["image"]) == "input.image"
    assert str(p.stages["match"].inputs["centerline"]) == "trace.centerline"
    assert p.stages["enhance"].params.sigmas == (2.0,)
    assert len(p.digest()) == 16 and p.digest() == validate_pipeline(_data(), registry=fake_plugins).digest()


def test_unknown_plugin_suggests_nearest_and_lists_kind(fake_plugins):
    (err,) = _errors(_data(stages__enhance__plugin="invrt"), fake_plugins)
    filters = ", ".join(fake_plugins.names("filter"))
    assert "invert" in filters
    assert err == f"[stages.enhance.plugin] unknown plugin 'invrt'; did you mean 'invert'? (filters: {filters})"


def test_param_out_of_bounds_names_key_and_value(fake_plugins):
    (err,) = _errors(_data(stages__trace__params={"length_px": 0}), fake_plugins)
    assert err == "stages.trace.params.length_px: Input should be greater than 1 (got 0)"


def test_unknown_param_suggests(fake_plugins):
    (err,) = _errors(_data(stages__trace__params={"lenght_px": 5}), fake_plugins)
    assert err.startswith("[stages.trace.params.lenght_px] unknown parameter 'lenght_px'; did you mean 'length_px'?")


def test_missing_stage_in_wiring(fake_plugins):
    (err,) = _errors(_data(stages__trace__inputs={"time": "arival.time"}), fake_plugins)
    assert err == "[stages.trace.inputs.time] stage 'arival' does not exist; did you mean 'arrival'? (stages: detect, enhance, arrival, trace, match)"


def test_missing_output_lists_outputs(fake_plugins):
    (err,) = _errors(_data(stages__trace__inputs={"time": "arrival.times"}), fake_plugins)
    assert err == "[stages.trace.inputs.time] stage 'arrival' has no output 'times'; did you mean 'time'? (outputs: time)"


def test_type_mismatch(fake_plugins):
    (err,) = _errors(_data(stages__trace__inputs={"time": "enhance.mask"}), fake_plugins)
    assert err == "[stages.trace.inputs.time] type mismatch: 'mask' of 'invert' is mask, 'time' of 'straight' takes field"


def test_duplicate_required_kind_and_ambiguous_wiring(fake_plugins):
    data = _data()
    data["stages"]["detect2"] = {"plugin": "fixed-tip"}
    data["stages"]["enhance2"] = {"plugin": "invert"}
    errs = _errors(data, fake_plugins)
    assert "[stages] 2 detector stages (detect, detect2): the result needs exactly one" in errs
    assert any(
        e.startswith("[stages.arrival.inputs.potential] not wired and several filter stages could give 'potential' (enhance, enhance2)")
        and 'potential = "enhance.potential"' in e
        for e in errs
    )


def test_an_optional_input_its_provider_does_not_give_stays_unwired(fake_plugins):
    from suturekit.framework.plugin import Filter
    from suturekit.framework.registry import Registry

    class Older(Filter):  # a filter plugin written before filters gave black_likeness
        name = "older"
        outputs = {k: v for k, v in Filter.outputs.items() if k != "black_likeness"}

        def enhance(self, gray, polarity):
            return gray, gray

    reg = Registry(dict(fake_plugins.plugins))
    reg.register(Older)
    p = validate_pipeline(_data(stages__enhance__plugin="older"), registry=reg)
    assert p.stages["trace"].inputs["black_likeness"] is None
    assert str(p.stages["trace"].inputs["response"]) == "enhance.response"
    # a filter that gives it is wired by default
    assert str(validate_pipeline(_data(), registry=fake_plugins).stages["trace"].inputs["black_likeness"]) == "enhance.black_likeness"


def test_real_cycle(fake_plugins):
    from suturekit.framework.plugin import Detector, Input
    from suturekit.framework.registry import Registry
    from suturekit.framework.types import FIELD

    class Looping(Detector):
        name = "looping"
        inputs = {**Detector.inputs, "hint": Input(FIELD, "solver.time", "a hint", optional=True)}

        def detect(self, image, ctx):
            return [[0.0, 0.0, 1.0]]

    reg = Registry(dict(fake_plugins.plugins))
    reg.register(Looping)
    errs = _errors(_data(stages__detect__plugin="looping"), reg)
    assert len(errs) == 1 and errs[0].startswith("[stages] the inputs form a cycle: ")
    assert "detect" in errs[0] and "arrival" in errs[0]


def test_all_errors_are_collected(fake_plugins):
    data = _data(stages__enhance__plugin="franji", stages__trace__params={"length_px": -3}, colour="red")
    errs = _errors(data, fake_plugins)
    assert len(errs) == 3
    assert errs[0].startswith("[colour] unknown key")
    assert any(e.startswith("[stages.enhance.plugin] unknown plugin 'franji'") for e in errs)
    assert any(e.startswith("stages.trace.params.length_px:") for e in errs)


def test_missing_required_kind_and_unwired_input(fake_plugins):
    data = _data()
    del data["stages"]["detect"]
    errs = _errors(data, fake_plugins)
    detectors = ", ".join(fake_plugins.names("detector"))
    assert "fixed-tip" in detectors and "manual" in detectors
    assert f"[stages] no detector stage: the result needs exactly one (detectors: {detectors})" in errs
    assert any(e.startswith("[stages.arrival.inputs.source] not wired and the pipeline has no detector stage") for e in errs)


def test_a_toml_cannot_name_a_module(fake_plugins):
    (err,) = _errors(_data(stages__enhance__plugin="os.system"), fake_plugins)
    assert err.startswith("[stages.enhance.plugin] unknown plugin 'os.system'")
    errs = _errors(_data(stages__enhance__module="os"), fake_plugins)
    assert errs == ["[stages.enhance.module] unknown key (keys: plugin, kind, params, inputs)"]


def test_overrides_validate_like_the_file(fake_plugins, fake_pipeline):
    p = load_pipeline(fake_pipeline, ["trace.length_px=12.5", "enhance.sigmas=[1.0, 3.0]"], registry=fake_plugins)
    assert p.stages["trace"].params.length_px == 12.5 and p.stages["enhance"].params.sigmas == (1.0, 3.0)
    with pytest.raises(ConfigError) as info:
        load_pipeline(fake_pipeline, ["trace.length_px=0"], registry=fake_plugins)
    assert info.value.errors == ["stages.trace.params.length_px: Input should be greater than 1 (got 0)"]
    with pytest.raises(ConfigError) as info:
        load_pipeline(fake_pipeline, ["trac.length_px=3"], registry=fake_plugins)
    assert "stage 'trac' does not exist; did you mean 'trace'?" in info.value.errors[0]
    with pytest.raises(ConfigError, match="expected STAGE.PARAM=VALUE"):
        load_pipeline(fake_pipeline, ["length_px=3"], registry=fake_plugins)


def test_override_plugin_swap_drops_params():
    data = apply_overrides(tomllib.loads(PIPELINE_TOML), ["enhance.plugin=other"])
    assert data["stages"]["enhance"] == {"plugin": "other"}


def test_parse_value():
    assert parse_value("3") == 3 and parse_value("2.5") == 2.5 and parse_value("true") is True
    assert parse_value("[1, 2]") == [1, 2] and parse_value("dark") == "dark" and parse_value('"x y"') == "x y"


def test_malformed_and_non_utf8_files(tmp_path, fake_plugins):
    bad = tmp_path / "bad.toml"
    bad.write_text("[stages.detect\nplugin = 'x'\n")
    with pytest.raises(UsageError, match=r"bad.toml: malformed TOML: "):
        load_pipeline(bad, registry=fake_plugins)
    latin = tmp_path / "latin.toml"
    latin.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(UsageError, match=r"latin.toml: not UTF-8 text \(byte 11\)"):
        load_pipeline(latin, registry=fake_plugins)
    with pytest.raises(UsageError, match="pipeline not found"):
        load_pipeline(tmp_path / "nope.toml", registry=fake_plugins)


def test_parse_assignments_reads_values_as_set_does_and_names_the_option():
    from suturekit.framework.pipeline import parse_assignments

    assert parse_assignments(["c_tip=0.5", "refine=false", " sigmas = [1, 2]", "model=/tmp/m.onnx"], "--param") == {
        "c_tip": 0.5, "refine": False, "sigmas": [1, 2], "model": "/tmp/m.onnx",
    }
    with pytest.raises(UsageError, match="--filter 'c_tip': expected NAME=VALUE"):
        parse_assignments(["c_tip"], "--filter")
