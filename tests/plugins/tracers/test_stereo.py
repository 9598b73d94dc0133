"""The two views' traces checked against each other (`_stereo`, `TracerPlugin.reconcile`) and
the tracers traced from a given end."""
from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
from helpers.tracing import (
    CAPSULE,
    PLUGINS,
    TRACE_FUNCTIONS,
    dense_polyline,
    lines_scene,
    ridge_response,
)
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.plugin import StageContext
from suturekit.plugins.tracers import FrontBack, Geodesic
from suturekit.plugins.tracers._stereo import ends_on_row, row_agreement, stereo_retrace

VERTICAL = np.column_stack([np.full(41, 5.0), np.arange(10.0, 51.0)])


def test_row_agreement_counts_the_rows_both_lines_pass_through():
    assert row_agreement(VERTICAL, VERTICAL + [30.0, 0.0]) == 1.0
    assert row_agreement(VERTICAL, VERTICAL + [0.0, 100.0]) == 0.0
    half = VERTICAL[:21]  # rows 10-30 of 10-50
    assert row_agreement(half, VERTICAL) == pytest.approx(21 / 41)
    # a long segment counts every row it crosses, not its two end rows
    assert row_agreement(VERTICAL[[0, -1]], VERTICAL) == 1.0


def test_ends_on_row_gives_one_pixel_per_crossing_within_the_columns():
    shape = (60, 120)
    lines = [dense_polyline(np.array([[x, 5.0], [x, 55.0]])) for x in (30.0, 70.0, 100.0)]
    response = np.max([ridge_response(shape, line, 1.2) for line in lines], axis=0)
    mask = response > 0.2
    time = np.zeros(shape)
    time[:, 90:] = np.inf  # the front never got to the third line
    found = ends_on_row(time, response, mask, 30.4, (0, 119))
    assert sorted(x for x, _ in found) == [30, 70]
    assert all(abs(y - 30.4) <= 2 for _, y in found)
    assert [x for x, _ in ends_on_row(time, response, mask, 30.0, (50, 119))] == [70]
    assert ends_on_row(time, response, mask, 30.0, (40, 60)) == []
    assert ends_on_row(time, response, mask, 500.0, (0, 119)) == []


def test_ends_on_row_gives_both_ends_of_a_stretch_along_the_row():
    # the thread's last 40 px run along row 30; its end (x = 80) is the run's far end, not where
    # the response peaks (x = 55)
    shape = (60, 120)
    line = dense_polyline(np.array([[30.0, 5.0], [40.0, 30.0], [80.0, 30.0]]))
    response = ridge_response(shape, line, 1.2) * (1.0 - 0.3 * np.abs(np.arange(120) - 55) / 60)[None, :]
    mask = response > 0.2
    time = np.zeros(shape)
    found = ends_on_row(time, response, mask, 30.0, (0, 119))
    xs = sorted(x for x, _ in found)
    assert any(abs(x - 80) <= 2 for x in xs) and any(abs(x - 55) <= 2 for x in xs)
    # a short crossing gives its strongest pixel only
    assert len(ends_on_row(time, response, mask, 12.0, (0, 119))) == 1


def _line(x0, y0, x1, y1, n=100):
    return np.column_stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)])


def test_stereo_retrace_leaves_traces_that_end_on_one_row():
    def fail(*_):
        raise AssertionError("nothing to retrace")

    lines = {"left": _line(200, 50, 300, 150), "right": _line(150, 50, 248, 155)}
    tips = {"left": np.array([200.0, 50.0]), "right": np.array([150.0, 50.0])}
    decision, payload = stereo_retrace(lines, tips, fail, fail, row_px=20)
    assert decision.view is None and payload is None


TIPS = {"left": np.array([200.0, 50.0]), "right": np.array([150.0, 50.0])}  # disparity 50 px


def _from_tip(view, end):
    """A retrace as a straight line from the view's tip to the end, the end as payload."""
    return _line(*TIPS[view], *end), (view, end)


def test_stereo_retrace_lengthens_a_view_that_took_a_short_wrong_line():
    # the right view took a 12 px stub off the tip; the left one went down 100 rows
    lines = {"left": _line(200, 50, 300, 150), "right": _line(150, 50, 141, 42, n=10)}
    asked = {}

    def candidates(view, row, x_range):
        asked[view] = (row, x_range)
        # on the stub's end row the left view's thread is near its tip
        return [(220, 150), (250, 151)] if view == "right" else [(193, 43)]

    decision, payload = stereo_retrace(lines, TIPS, candidates, _from_tip, row_px=20, disparity_slack=0.25,
                                       disparity_margin_px=20)
    # each view searched the other's end row, where the tips' disparity puts it (± 32.5 px)
    assert asked["right"][0] == 150.0 and asked["right"][1] == pytest.approx((250 - 32.5, 250 + 32.5))
    assert asked["left"][0] == 42.0 and asked["left"][1] == pytest.approx((191 - 32.5, 191 + 32.5))
    # the right view's new trace is the longer one: kept (the left one's would be shorter)
    assert decision.view == "right" and payload[0] == "right" and decision.end == payload[1]
    assert decision.agreement_after > decision.agreement_before


def test_stereo_retrace_shortens_a_view_that_ran_past_the_end():
    # the left view ran on past the end (row 150) to row 172; the right one stopped at 150
    lines = {"left": np.vstack([_line(200, 50, 300, 150), _line(300, 150, 322, 172)[1:]]), "right": _line(150, 50, 250, 150)}
    ends = {"left": [(300, 150)], "right": []}  # nothing on row 172 in the right view
    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], _from_tip, row_px=20, past_agreement=0.8)
    assert decision.view == "left" and payload == ("left", (300, 150))
    assert decision.agreement_before >= 0.8 and decision.agreement_after == 1.0
    # where the traces shared few rows the view went astray rather than past the end: no cut
    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], _from_tip, row_px=20, past_agreement=0.9)
    assert decision.view == "" and payload is None


def _path(*vertices):
    return np.vstack([_line(*a, *b)[(1 if i else 0):] for i, (a, b) in enumerate(pairwise(vertices))])


def test_stereo_retrace_lengthens_a_view_though_the_two_shared_every_row():
    # the thread goes down to row 150 and back up to row 120; the right view stopped at the
    # bottom: both cover rows 50-150, but the ends lie 30 rows apart
    lines = {"left": _path((200, 50), (300, 150), (330, 120)), "right": _path((150, 50), (250, 150))}
    ends = {"right": [(280, 120)], "left": [(300, 150)]}

    def retrace(view, end):
        line = _path((150, 50), (250, 150), end) if view == "right" else _path((200, 50), end)
        return line, (view, end)

    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], retrace, row_px=20)
    assert decision.agreement_before == 1.0 and decision.view == "right" and payload == ("right", (280, 120))


def test_stereo_retrace_does_not_lengthen_a_view_onto_a_weak_line_past_the_end():
    # the thread ends on row 150; the left view ran on down a crease to row 172, the right one
    # stopped at the end. Both views show the crease on those rows, so tracing the right view
    # on to row 172 shares every row as well as cutting the left one back does; only the
    # crease's weak response tells them apart.
    lines = {"left": _path((200, 50), (300, 150), (322, 172)), "right": _path((150, 50), (250, 150))}
    ends = {"left": [(300, 150)], "right": [(272, 172)]}

    def retrace(view, end):
        if view == "right":
            return _path((150, 50), (250, 150), end), (view, end)
        return _path((200, 50), end), (view, end)

    def response_along(view, points):
        points = np.asarray(points)
        return np.where(points[:, 1] > 150.5, 0.05, 0.8)  # the thread answers 0.8, the crease 0.05

    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], retrace, row_px=20,
                                       response_along=response_along)
    assert decision.view == "left" and payload == ("left", (300, 150))
    # without the responses the lengthening wins the tie
    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], retrace, row_px=20)
    assert decision.view == "right" and payload == ("right", (272, 172))


def test_stereo_retrace_weighs_a_weak_extension_against_the_new_trace_own_with_weak_own():
    """A thick thread: the right view stopped at row 150, the left reached the end on row 172. The
    old right trace ran on the thread's axis (0.8); its retrace runs along the thread's edge
    (0.2, and 0.05 past row 150, a quarter of that): weighed against the old trace's 0.8 the
    added part is weak, against the retrace's own 0.2 it is not."""
    lines = {"left": _path((200, 50), (322, 172)), "right": _path((150, 50), (250, 150))}
    ends = {"left": [], "right": [(272, 172)]}

    def retrace(view, end):
        return _path((150, 50), (250, 150), end), (view, end)

    def response_along(view, points):
        points = np.asarray(points)
        on_old = len(points) == len(lines["right"]) and np.array_equal(points, lines["right"])
        return np.full(len(points), 0.8) if on_old else np.where(points[:, 1] > 150.5, 0.05, 0.2)

    refused, _ = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], retrace, row_px=20, response_along=response_along)
    assert refused.view == ""
    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], retrace, row_px=20,
                                       response_along=response_along, weak_own=True)
    assert decision.view == "right" and payload == ("right", (272, 172))


def test_stereo_retrace_prefers_the_new_trace_sharing_most_rows():
    # the right view ran past the end (row 150) to row 172; traced again from row 150 it either
    # stops there (sharing every row with the left view) or runs on and comes back (longer,
    # sharing no more rows than before): the one sharing most wins, though shorter
    lines = {"left": _line(200, 50, 300, 150), "right": _path((150, 50), (250, 150), (272, 172))}
    ends = {"right": [(290, 150), (250, 150)], "left": []}

    def retrace(view, end):
        line = _path((150, 50), (250, 150), (272, 172), end) if end == (290, 150) else _path((150, 50), end)
        return line, end

    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], retrace, row_px=20)
    assert decision.view == "right" and payload == (250, 150) and decision.agreement_after == 1.0


def test_stereo_retrace_keeps_the_old_traces_when_no_new_one_ends_on_the_row():
    lines = {"left": _line(200, 50, 300, 150), "right": _line(150, 50, 141, 42, n=10)}
    # the tracer's own cuts stopped the new trace 30 rows short of the end row
    decision, payload = stereo_retrace(lines, TIPS, lambda *a: [(250, 150)], lambda v, e: (_line(150, 50, 220, 120), e))
    assert decision.view == "" and decision.end is None and payload is None
    # and no candidate at all
    decision, payload = stereo_retrace(lines, TIPS, lambda *a: [], lambda v, e: None)
    assert decision.view == "" and payload is None


@pytest.mark.parametrize("name", TRACE_FUNCTIONS)
def test_a_given_end_is_traced_down_from(name):
    thread = dense_polyline(np.array([[10.0, 30.0], [110.0, 30.0]]))
    time, response, mask = lines_scene((60, 120), [thread])
    trace = TRACE_FUNCTIONS[name](time, response, mask, thread[0], end=(60.0, 30.0))
    assert abs(trace.end[0] - 60.0) < 3.0 and abs(trace.end[1] - 30.0) < 1.0
    assert np.allclose(trace.centerline[0], thread[0], atol=1.5)
    unreached = time.copy()
    unreached[:, 100:] = np.inf
    with pytest.raises(ReconstructionError, match="did not reach the given end"):
        TRACE_FUNCTIONS[name](unreached, response, mask, thread[0], end=(105.0, 30.0))
    with pytest.raises(ReconstructionError, match="bad end"):
        TRACE_FUNCTIONS[name](time, response, mask, thread[0], end=(500.0, 30.0))


def _views(disparity=40.0):
    """Both views of one diagonal thread (the right one shifted left by ``disparity``), their
    tracer inputs."""
    left = dense_polyline(np.array([[60.0, 10.0], [150.0, 100.0]]))
    inputs = {}
    for view, line in (("left", left), ("right", left - [disparity, 0.0])):
        time, response, mask = lines_scene((120, 180), [line])
        inputs[view] = {"time": time, "response": response, "mask": mask, "tip": line[0].copy()}
    return left, inputs


@pytest.mark.parametrize("name", PLUGINS)
def test_reconcile_traces_a_view_that_went_astray_again(name):
    _, inputs = _views()
    plugin = PLUGINS[name](PLUGINS[name].Params(**CAPSULE))
    outputs = {v: plugin.run(inputs[v], StageContext(stage="trace", view=v, rng=np.random.default_rng(0)))
               for v in ("left", "right")}
    sound = {v: dict(o) for v, o in outputs.items()}
    # as if the right view had taken a stub off the tip: 12 px the wrong way
    stub = inputs["right"]["tip"] + np.column_stack([np.linspace(0, -8, 12), np.linspace(0, 9, 12)])
    outputs["right"] = {**outputs["right"], "centerline": stub, "end": stub[-1]}
    logged = []
    ctx = StageContext(stage="trace", view=None, rng=np.random.default_rng(0), _logger=lambda *a: logged.append(a))
    mended = plugin.reconcile(outputs, ctx)
    assert mended["left"] is outputs["left"]
    # what was replaced is logged under the view it belonged to
    assert [(name, view) for name, _, view in logged] == [("astray_centerline", "right")]
    assert np.array_equal(logged[0][1], stub)
    assert np.hypot(*(mended["right"]["end"] - sound["right"]["end"])) < 2.0
    assert abs(mended["right"]["end"][1] - mended["left"]["end"][1]) < 2.0
    # the views were forgotten: a second reconcile (a new pair without run) changes nothing
    assert plugin.reconcile(outputs, ctx) is outputs


@pytest.mark.parametrize("cls", [FrontBack, Geodesic])
def test_reconcile_is_off_with_stereo_check_false_and_keeps_agreeing_views(cls):
    _, inputs = _views()
    for check in (True, False):
        plugin = cls(cls.Params(**CAPSULE, stereo_check=check))
        outputs = {v: plugin.run(inputs[v], StageContext(stage="trace", view=v, rng=np.random.default_rng(0)))
                   for v in ("left", "right")}
        ctx = StageContext(stage="trace", view=None, rng=np.random.default_rng(0))
        if check:
            assert plugin.reconcile(outputs, ctx) is outputs  # the two ends share a row
        else:
            stub = outputs["right"]["centerline"][:12]
            bad = {**outputs, "right": {**outputs["right"], "centerline": stub, "end": stub[-1]}}
            assert plugin.reconcile(bad, ctx) is bad


def test_stereo_retrace_traces_past_a_junction_cut_only_where_no_retrace_will_do():
    # the right view stopped at a sharp bend (row 100) where its junction cut fires: traced
    # again from the left view's end row (150) the cut still moves the end off that row
    lines = {"left": _line(200, 50, 300, 150), "right": _path((150, 50), (180, 100))}
    ends = {"right": [(250, 150)], "left": [(230, 100)]}

    def cut(view, end):
        return (_path((150, 50), (180, 100)), ("cut", end)) if view == "right" else _from_tip(view, end)

    def uncut(view, end):
        return _path((150, 50), (180, 100), end), ("uncut", end)

    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], cut, row_px=20, retrace_uncut=uncut)
    assert decision.view == "right" and payload == ("uncut", (250, 150)) and decision.agreement_after == 1.0
    # without the fallback no new trace is kept
    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], cut, row_px=20)
    assert decision.view == "" and payload is None
    # a retrace with the cuts that will do is kept, and the uncut one is never asked for
    def never(*_):
        raise AssertionError("the cut retrace would do")

    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], _from_tip, row_px=20, retrace_uncut=never)
    assert decision.view == "right" and payload == ("right", (250, 150))
    # where the two traces mostly agreed (one ran past the end), the cut is not undone
    lines = {"left": _line(200, 50, 300, 150), "right": _path((150, 50), (250, 150), (252, 172))}
    ends = {"right": [(250, 150)], "left": [(302, 172)]}
    decision, payload = stereo_retrace(
        lines, TIPS, lambda v, *a: ends[v], lambda v, e: (_line(*TIPS[v], 0, 0), e), row_px=20, retrace_uncut=never
    )
    assert decision.view == "" and payload is None


def test_shorten_past_end_cuts_a_view_that_ran_past_the_end_once_the_other_reached_it():
    from suturekit.plugins.tracers._stereo import shorten_past_end

    # the thread ends on row 150; the right view (just lengthened) ends there, the left one
    # ran on down a crease to row 168 and back up to row 153: their end rows agree within 3
    lines = {"left": _path((200, 50), (300, 150), (318, 168), (340, 153)), "right": _path((150, 50), (250, 150))}
    ends = {"left": [(300, 150), (343, 150)]}
    decision_end, payload = shorten_past_end(lines, TIPS, "left", lambda v, *a: ends[v], _from_tip)
    assert decision_end == (300, 150) and payload == ("left", (300, 150))
    # on rows the other view shares, the overshoot is not told from a stretch along the row
    lines = {"left": _path((200, 50), (300, 150), (360, 150), (355, 145)), "right": _path((150, 50), (250, 150))}
    assert shorten_past_end(lines, TIPS, "left", lambda v, *a: ends[v], _from_tip) == (None, None)
    # a few px of end jitter is not cut
    lines = {"left": _path((200, 50), (300, 150), (310, 152)), "right": _path((150, 50), (250, 150))}
    assert shorten_past_end(lines, TIPS, "left", lambda v, *a: ends[v], _from_tip) == (None, None)
    # nor a view that shared few rows with the other (it went astray, not past the end)
    lines = {"left": _path((200, 50), (210, 60), (400, 60), (300, 150)), "right": _path((150, 50), (250, 150))}
    assert shorten_past_end(lines, TIPS, "left", lambda v, *a: ends[v], _from_tip, past_agreement=0.99) == (None, None)


def test_stereo_retrace_shortens_only_where_the_rows_differ_by_more_than_shorten_row_px():
    # the left view ran 17 rows past the end: beyond row_px 15, so the views are checked, but a
    # cut needs the rows more than shorten_row_px apart; a lengthening only row_px
    lines = {"left": np.vstack([_line(200, 50, 300, 150), _line(300, 150, 317, 167)[1:]]), "right": _line(150, 50, 250, 150)}
    ends = {"left": [(300, 150)], "right": []}
    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], _from_tip, row_px=15, shorten_row_px=20)
    assert decision.view == "" and payload is None
    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], _from_tip, row_px=15, shorten_row_px=16)
    assert decision.view == "left" and payload == ("left", (300, 150))
    # the right view stopped 17 rows short: lengthened at row_px 15 whatever shorten_row_px
    lines = {"left": _line(200, 50, 300, 150), "right": _line(150, 50, 233, 133)}
    ends = {"right": [(250, 150)], "left": []}
    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], _from_tip, row_px=15, shorten_row_px=20)
    assert decision.view == "right" and payload == ("right", (250, 150))


def test_stereo_retrace_reads_a_faint_end_again_where_the_end_rule_moved_it_off_the_row():
    """The thread fades towards its end in the right view: traced from the left view's end row,
    its end rule pulls the end 18 rows back up (off the row); read at a lower level the retrace
    ends on the row and, longer than before, is kept. A view that would get shorter is not."""
    # the left view reached the end (row 150); the right stopped on row 120
    lines = {"left": _line(200, 50, 300, 150), "right": _line(150, 50, 220, 120)}
    ends = {"right": [(250, 150)], "left": [(270, 120)]}

    def pulled_back(view, end):
        if view == "right":
            return _line(150, 50, 232, 132), ("pulled back", end)  # off the row
        return _from_tip(view, end)

    def faint(view, end):
        return _from_tip(view, end)[0], ("faint", view, end)

    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], pulled_back, row_px=20, retrace_faint=faint)
    assert decision.view == "right" and payload == ("faint", "right", (250, 150))
    # without the faint reading the right view is not lengthened
    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], pulled_back, row_px=20)
    assert decision.view != "right"
    # a faint reading that ends on the row but shorter than the old trace is not taken
    lines = {"left": _line(200, 50, 300, 150), "right": _path((150, 50), (260, 120), (150, 122))}
    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], pulled_back, row_px=20, retrace_faint=faint)
    assert payload != ("faint", "right", (250, 150))


@pytest.mark.parametrize("accept_px, lengthened", [(8.0, False), (15.0, True)])
def test_stereo_retrace_accepts_a_retrace_that_ends_a_little_short_of_the_row(accept_px, lengthened):
    # the right view stopped at row 100 (a bend where the thread crosses its shadow, 9302
    # 0008-dark); traced again from the left view's end row, 150, its own end rules stop it 12
    # rows short of that row
    lines = {"left": _line(200, 50, 300, 150), "right": _line(150, 50, 200, 100, n=50)}
    ends = {"right": [(250, 150)], "left": []}

    def retrace(view, end):
        line = _line(*TIPS[view], 238, 138)  # 12 rows short of the end asked for
        return line, (view, end)

    decision, payload = stereo_retrace(lines, TIPS, lambda v, *a: ends[v], retrace, row_px=20, accept_px=accept_px)
    assert (decision.view == "right" and payload == ("right", (250, 150))) is lengthened
    if not lengthened:
        assert payload is None
