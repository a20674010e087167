"""Sliders that also work offline: one drawing function, shown live in JupyterLab and as fixed states on a page.

A chapter writes `draw(fig, **state)`: it draws one setting of its sliders into a matplotlib figure or subfigure
(making its own axes there) and may return numbers about that setting. Then

- `render_states(draw, states)` draws a few chosen settings one under the other (or in `ncols` columns), one
  panel each: a matplotlib subfigure titled by its setting. It returns the figure and what `draw` returned for
  each setting. That figure is what a page built offline (the book) shows, and the numbers are what the chapter
  prints and checks;
- `live(draw, controls)` wraps the same function in `ipywidgets.interactive`: in JupyterLab the sliders
  redraw it. A page needs the JavaScript widget manager to show such a widget, and the book has none offline
  (it would load it from a CDN), so the book's build puts a note in its place (`dacsac_lite.book.widget_notes`).

Give `live` the `states` of the static figure too: it checks that each one is a setting its controls can
reach, so the page shows what a reader of the notebook can set.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from matplotlib.figure import Figure, SubFigure

PAGE_WIDTH = 6.8  # inches: the text column of the book (about 6.9 in), where a figure keeps its font sizes


def format_value(value: Any) -> str:
    """A setting's value for a title: numbers to 3 significant digits (30, 0.2, 0.125), text as it is."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    return f"{value:.3g}"


def format_state(state: Mapping[str, Any]) -> str:
    """The default panel title: "alpha = 30, beta = 0.2"."""
    return ", ".join(f"{name} = {format_value(value)}" for name, value in state.items())


@dataclass
class StateRender:
    """The figure of `render_states`: its panels (one subfigure per state, in order) and what `draw` returned."""

    figure: Figure
    panels: list[SubFigure]
    states: list[dict[str, Any]]
    results: list[Any]


def _titles(title, states: list[dict]) -> list[str | None]:
    if title is None:
        return [None] * len(states)
    if callable(title):
        return [title(s) for s in states]
    titles = list(title)
    if len(titles) != len(states):
        raise ValueError(f"{len(titles)} titles for {len(states)} states")
    return titles


def render_states(
    draw: Callable[..., Any],
    states: Sequence[Mapping[str, Any]],
    ncols: int = 1,
    panel_height: float = 2.0,
    width: float = PAGE_WIDTH,
    title: Callable[[dict], str] | Sequence[str] | None = format_state,
    fontsize: float = 10,
    legend: bool = False,
) -> StateRender:
    """Draw every state with `draw(panel, **state)` into its own panel of one figure (constrained layout).

    `ncols` panels per row, each `panel_height` inches tall; the figure is `width` inches wide (the page's
    column by default). `title`: a function of the state (default `format_state`), one string per state, or
    None for no panel titles. `legend`: one legend for all panels, below them, of the labelled artists of the
    first panel (so that `draw` need not repeat a legend in every panel). The figure is made with pyplot, so a
    notebook shows it at the end of the cell.
    """
    import matplotlib.pyplot as plt

    states = [dict(s) for s in states]
    if not states:
        raise ValueError("render_states needs at least one state")
    if ncols < 1:
        raise ValueError(f"ncols must be at least 1, got {ncols}")
    titles = _titles(title, states)
    ncols = min(ncols, len(states))
    nrows = math.ceil(len(states) / ncols)
    fig = plt.figure(figsize=(width, panel_height * nrows), layout="constrained")
    panels = list(fig.subfigures(nrows, ncols, squeeze=False).ravel()[: len(states)])
    results = []
    for panel, state, text in zip(panels, states, titles):
        results.append(draw(panel, **state))
        if text:
            panel.suptitle(text, fontsize=fontsize)
    if legend:
        entries = {}
        for ax in panels[0].axes:
            for handle, label in zip(*ax.get_legend_handles_labels()):
                entries.setdefault(label, handle)
        if not entries:
            raise ValueError("legend=True, but the first panel has no labelled artist")
        fig.legend(list(entries.values()), list(entries), loc="outside lower center", ncols=min(len(entries), 4),
                   fontsize=fontsize - 1, frameon=False)
    return StateRender(fig, panels, states, results)


def _reachable(control, value) -> bool:
    """Whether an ipywidgets control can take `value` (a slider: inside its range; a selection: one of its options)."""
    options = getattr(control, "_options_values", None)
    if options is not None:
        return value in options
    if hasattr(control, "min") and hasattr(control, "max"):
        return control.min <= value <= control.max
    if hasattr(control, "value"):  # a checkbox, a text box: any value of its type
        return isinstance(value, type(control.value))
    return False


def controls_of(widget) -> dict[str, Any]:
    """The controls of an `ipywidgets.interactive` (from `live`) by parameter name, its fixed parameters left out."""
    import ipywidgets

    return {c._kwarg: c for c in widget.kwargs_widgets if not isinstance(c, ipywidgets.fixed)}


def check_states(widget, states: Sequence[Mapping[str, Any]]) -> None:
    """Raise ValueError unless every state names only controls of `widget` (from `live`) with values they can take."""
    controls = controls_of(widget)
    for state in states:
        for name, value in state.items():
            if name not in controls:
                raise ValueError(f"state {dict(state)} names {name!r}, which is no control of the widget ({sorted(controls)})")
            if not _reachable(controls[name], value):
                raise ValueError(f"state {dict(state)}: the control {name!r} cannot take {value!r}")


def live(
    draw: Callable[..., Any],
    controls: Mapping[str, Any],
    figsize: tuple[float, float] = (PAGE_WIDTH, 2.0),
    states: Sequence[Mapping[str, Any]] | None = None,
    **fixed: Any,
):
    """`draw(fig, **setting)` behind sliders: an `ipywidgets.interactive` (display it, or end a cell with it).

    `controls`: parameter name -> an ipywidgets control (`FloatSlider(...)`, `Dropdown(...)`) or one of
    `interact`'s abbreviations (`(min, max, step)`, a list of options). `fixed`: further parameters passed
    unchanged. Each change draws a new figure of `figsize` inches (constrained layout). `states`: the settings
    of the chapter's static figure, checked with `check_states`.
    """
    import ipywidgets
    import matplotlib.pyplot as plt

    def show(**setting):
        fig = plt.figure(figsize=figsize, layout="constrained")
        draw(fig, **setting)
        plt.show()  # inline backend: into the widget's output area
        plt.close(fig)

    widget = ipywidgets.interactive(show, **controls, **{k: ipywidgets.fixed(v) for k, v in fixed.items()})
    if states is not None:
        check_states(widget, states)
    return widget
