"""Sliders that work offline (`dacsac_lite.sliders`): one panel per static state, the live widget's controls."""

from __future__ import annotations

import ipywidgets
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pytest

from dacsac_lite import sliders


def draw_line(fig, slope=1.0, kind="line"):
    """Two axes per state; returns a number about the state."""
    left, right = fig.subplots(1, 2)
    left.plot([0, 1], [0, slope])
    right.set_title(kind)
    return 2 * slope


STATES = [{"slope": 0.5}, {"slope": 1.0, "kind": "steep"}, {"slope": 2.0}]


def test_static_render_has_one_panel_per_state():
    out = sliders.render_states(draw_line, STATES, ncols=2, panel_height=1.5)
    try:
        assert len(out.panels) == 3 and out.results == [1.0, 2.0, 4.0] and out.states == STATES
        assert [len(p.axes) for p in out.panels] == [2, 2, 2]  # each state drew into its own panel
        assert len(out.figure.axes) == 6
        assert tuple(out.figure.get_size_inches()) == (sliders.PAGE_WIDTH, 3.0)  # 2 rows of 1.5 in
        titles = [p._suptitle.get_text() for p in out.panels]
        assert titles == ["slope = 0.5", "slope = 1, kind = steep", "slope = 2"]
        assert out.panels[1].axes[1].get_title() == "steep"
    finally:
        plt.close(out.figure)


def test_static_render_titles_and_errors():
    out = sliders.render_states(draw_line, STATES[:2], title=["a", "b"])
    assert [p._suptitle.get_text() for p in out.panels] == ["a", "b"]
    plt.close(out.figure)
    out = sliders.render_states(draw_line, STATES[:1], title=None)
    assert out.panels[0]._suptitle is None
    plt.close(out.figure)
    with pytest.raises(ValueError, match="2 titles for 3 states"):
        sliders.render_states(draw_line, STATES, title=["a", "b"])
    with pytest.raises(ValueError, match="at least one state"):
        sliders.render_states(draw_line, [])
    assert sliders.format_state({"alpha": 30.0, "beta": 0.125, "on": True, "x": 1 / 3}) == (
        "alpha = 30, beta = 0.125, on = True, x = 0.333")


def test_live_widget_has_the_sliders():
    calls = []

    def draw(fig, slope=1.0, kind="line", offset=0.0):
        calls.append((slope, kind, offset))
        fig.subplots().plot([0, 1], [offset, offset + slope])

    controls = {"slope": ipywidgets.FloatSlider(1.0, min=0.0, max=3.0, step=0.5), "kind": ["line", "steep"]}
    before = set(plt.get_fignums())
    widget = sliders.live(draw, controls, states=STATES, offset=0.25)
    assert isinstance(widget, ipywidgets.interactive)
    kinds = sliders.controls_of(widget)
    assert sorted(kinds) == ["kind", "slope"]  # the fixed offset is no control
    assert isinstance(kinds["slope"], ipywidgets.FloatSlider) and kinds["slope"].max == 3.0
    assert isinstance(kinds["kind"], ipywidgets.Dropdown) and kinds["kind"].options == ("line", "steep")
    assert any(isinstance(c, ipywidgets.Output) for c in widget.children)  # where the figure is drawn
    kinds["slope"].value = 2.5  # moving a slider redraws, with the fixed parameter passed on
    assert calls[-1] == (2.5, "line", 0.25)
    assert set(plt.get_fignums()) == before  # each redraw's figure is closed after it is shown


def test_live_widget_refuses_states_it_cannot_reach():
    controls = {"slope": ipywidgets.FloatSlider(1.0, min=0.0, max=3.0), "kind": ["line", "steep"]}
    with pytest.raises(ValueError, match="cannot take 4.0"):
        sliders.live(draw_line, controls, states=[{"slope": 4.0}])
    with pytest.raises(ValueError, match="cannot take 'flat'"):
        sliders.live(draw_line, controls, states=[{"kind": "flat"}])
    with pytest.raises(ValueError, match="no control"):
        sliders.live(draw_line, controls, states=[{"width": 1}])
