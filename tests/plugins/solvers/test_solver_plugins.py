"""The fmm and mfmm solver plugins: registration, params, run, early stopping."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from suturekit.framework.plugin import Solver, StageContext
from suturekit.framework.registry import build_registry
from suturekit.plugins.solvers import arrival_time, fmm, mfmm
from suturekit.plugins.solvers.early_stop import source_component

PLUGINS = [fmm.FMM, mfmm.MFMM]
SHAPE = (120, 160)


def _ctx():
    logged = {}
    ctx = StageContext(
        stage="arrival", view="left", rng=np.random.default_rng(0), _logger=logged.__setitem__
    )
    return ctx, logged


def _thread_scene():
    """A fast curved band (potential 0.01) on a slow background (potential 1), and its mask."""
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    centre = 40 + 25 * np.sin(x / 25.0)
    mask = (np.abs(y - centre) <= 1.5) & (x >= 10) & (x < 100)
    potential = np.where(mask, 0.01, 1.0)
    tip = np.array([10.0, float(np.round(centre[0, 10]))])
    return potential, mask, tip


@pytest.mark.parametrize("plugin", PLUGINS)
def test_registered_through_the_hook(plugin):
    module = fmm if plugin is fmm.FMM else mfmm
    found = []
    module.suturekit_register_plugins(found.append)
    assert found == [plugin] and issubclass(plugin, Solver)
    registry = build_registry(builtins=[module.__name__], entry_points=False)
    assert registry.get("solver", plugin.name) is plugin


def test_defaults():
    assert fmm.FMM().params.order == 1 and mfmm.MFMM().params.order == 2
    assert mfmm.MFMM().params.combine == "aligned" and mfmm.MFMM().params.source_radius == 2
    for plugin in PLUGINS:
        p = plugin().params
        assert p.stop == "mask-component" and p.max_time is None and p.mask_dilation_px == 3


@pytest.mark.parametrize("plugin", PLUGINS)
@pytest.mark.parametrize(
    "bad",
    [
        {"order": 3},
        {"stop": "sometimes"},
        {"max_time": 0},
        {"max_time": -2.0},
        {"mask_dilation_px": -1},
        {"snap_radius_px": -1.0},
        {"unknown": 1},
    ],
)
def test_params_are_checked(plugin, bad):
    with pytest.raises(ValidationError):
        plugin.Params(**bad)


@pytest.mark.parametrize("bad", [{"combine": "max"}, {"source_radius": -1}, {"source_radius": 65}])
def test_mfmm_params_are_checked(bad):
    with pytest.raises(ValidationError):
        mfmm.MFMMParams(**bad)


def test_params_describe_every_field():
    for plugin in PLUGINS:
        for name, info in plugin.Params.model_fields.items():
            assert info.description, name


@pytest.mark.parametrize("plugin", PLUGINS)
def test_run_without_early_stop_is_arrival_time_of_the_inverse_potential(plugin):
    potential, mask, tip = _thread_scene()
    ctx, _ = _ctx()
    p = plugin.Params(stop="none")
    out = plugin(p).run(
        {"potential": potential.astype(np.float32), "source": tip, "mask": mask}, ctx
    )
    options = {
        "order": p.order,
        **({"combine": p.combine, "source_radius": p.source_radius} if plugin is mfmm.MFMM else {}),
    }
    expected = arrival_time(
        1.0 / potential.astype(np.float32).astype(np.float64), tip, scheme=plugin.name, **options
    )
    np.testing.assert_array_equal(out["time"], expected)
    assert Solver.outputs["time"].type.check(out["time"]) is None


@pytest.mark.parametrize("plugin", PLUGINS)
def test_mask_component_stops_early(plugin):
    potential, mask, tip = _thread_scene()
    ctx, logged = _ctx()
    stopped = plugin().run({"potential": potential, "source": tip, "mask": mask}, ctx)["time"]
    full = plugin(plugin.Params(stop="none")).run({"potential": potential, "source": tip}, ctx)[
        "time"
    ]
    reached = np.isfinite(stopped)
    assert reached[mask].all()  # the whole thread, with its margin
    assert reached[logged["stop_mask"]].all()
    np.testing.assert_array_equal(stopped[reached], full[reached])
    assert reached.mean() < 0.5


@pytest.mark.parametrize("plugin", PLUGINS)
def test_no_mask_or_no_mask_near_the_source_means_no_early_stop(plugin):
    potential, mask, tip = _thread_scene()
    ctx, logged = _ctx()
    assert np.isfinite(plugin().run({"potential": potential, "source": tip}, ctx)["time"]).all()
    far_tip = np.array([150.0, 110.0])
    assert np.isfinite(
        plugin().run({"potential": potential, "source": far_tip, "mask": mask}, ctx)["time"]
    ).all()
    assert "stop_mask" not in logged


@pytest.mark.parametrize("plugin", PLUGINS)
def test_max_time_param(plugin):
    potential, _mask, tip = _thread_scene()
    ctx, _ = _ctx()
    full = plugin(plugin.Params(stop="none")).run({"potential": potential, "source": tip}, ctx)[
        "time"
    ]
    limited = plugin(plugin.Params(stop="none", max_time=5.0)).run(
        {"potential": potential, "source": tip}, ctx
    )["time"]
    assert np.isinf(limited[full > 5.0]).all() and (limited[full <= 5.0] == full[full <= 5.0]).all()


@pytest.mark.parametrize("value", [0.0, -1.0, np.nan, np.inf])
def test_bad_potential(value):
    potential, mask, tip = _thread_scene()
    potential[3, 4] = value
    ctx, _ = _ctx()
    with pytest.raises(ValueError, match="potential"):
        mfmm.MFMM().run({"potential": potential, "source": tip, "mask": mask}, ctx)


# ------------------------------------------------------------------------ source_component
def test_source_component_picks_the_dilated_component_holding_the_source():
    mask = np.zeros((40, 60), bool)
    mask[10, 5:20] = True
    mask[10, 22:30] = True  # 2 px gap: bridged by the dilation
    mask[30, 5:50] = True  # another thread, far away
    component = source_component(mask, np.array([6.0, 10.0]), dilation_px=3)
    assert component[10, 5:30].all() and not component[30].any()
    assert component[13, 10] and not component[14, 10]  # a 3 px margin
    undilated = source_component(mask, np.array([6.0, 10.0]), dilation_px=0)
    assert undilated.sum() == 15


def test_source_component_snaps_to_the_nearest_component():
    mask = np.zeros((40, 60), bool)
    mask[10, 5:20] = True
    mask[30, 5:50] = True
    near_second = source_component(mask, np.array([30.0, 24.0]), dilation_px=1, snap_radius_px=6)
    assert near_second[30, 5:50].all() and not near_second[10].any()
    assert source_component(mask, np.array([30.0, 20.0]), dilation_px=1, snap_radius_px=5) is None
    assert source_component(None, np.array([1.0, 1.0])) is None
    assert source_component(np.zeros((40, 60), bool), np.array([1.0, 1.0])) is None


@pytest.mark.parametrize("plugin", PLUGINS)
def test_runs_again_and_on_two_threads_as_the_pure_function(plugin):
    from concurrent.futures import ThreadPoolExecutor

    solver = plugin(plugin.Params(stop="none"))
    potential, mask, tip = _thread_scene()
    expected = arrival_time(1.0 / potential, tip, scheme=solver.scheme, **solver.marching_options())
    small = potential[:60, :90].copy()
    expected_small = arrival_time(1.0 / small, tip, scheme=solver.scheme, **solver.marching_options())

    def run(field):
        return solver.run({"potential": field, "source": tip, "mask": mask}, _ctx()[0])["time"]

    first, other_shape, again = run(potential), run(small), run(potential)
    assert np.array_equal(first, expected) and np.array_equal(again, expected)
    assert np.array_equal(other_shape, expected_small)
    with ThreadPoolExecutor(2) as pool:  # the two views march at once
        results = list(pool.map(run, [potential, small] * 4))
    for i, time in enumerate(results):
        assert np.array_equal(time, expected if i % 2 == 0 else expected_small)
