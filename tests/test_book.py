"""The Jupyter Book (`dacsac_lite.book`, `book/`).

The conversion of exercises into sphinx-exercise blocks and the book's files are checked always. The
full build executes every chapter once more (on top of nbval and the classroom test) and runs
jupyter-book; it runs when DACSAC_BOOK=1 (`DACSAC_BOOK=1 python -m pytest tests/test_book.py`) and needs
the book extra (`pip install -e ".[book]"`). DACSAC_BOOK_REUSE=1 checks the book already in
book/_build (and book/chapters) instead of building it again.

The built book is checked as a reader sees it (issue 19): no markdown table left as raw `| --- |` text, no
MyST fence left unparsed, and no figure whose smallest font appears under 8 pt on the page (each PNG of the
build records its smallest font, `dacsac_lite.book.figure_fonts`). With a headless Chromium on the PATH
(`chromium`; `/work/shared/tools/screenshot.sh` installs one), every chapter page is also opened at
1280 x 800: no display equation wider than its room, no table wider than the text column, no printed
output running past its box, and no table printed as text that would wrap.

Sliders (issue 19): no page holds a widget view or the widget manager's script (offline its area stays empty);
each live widget shows a note instead, and each figure of `sliders.render_states` is on its page.
"""

from __future__ import annotations

import base64
import html
import html.parser
import json
import os
import re
import shutil
import struct
import subprocess
import time
from pathlib import Path

import nbformat
import pytest
import yaml

from dacsac_lite import book
from dacsac_lite.classroom import is_exercise

ROOT = Path(__file__).resolve().parents[1]
BOOK = ROOT / "book"
CHAPTERS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))


def _notebook(*cells: tuple[str, str]) -> nbformat.NotebookNode:
    make = {"md": nbformat.v4.new_markdown_cell, "code": nbformat.v4.new_code_cell}
    return nbformat.v4.new_notebook(cells=[make[kind](src) for kind, src in cells])


EXERCISE_1 = "def my_f(x):\n    ### BEGIN SOLUTION\n    return 2 * x\n    ### END SOLUTION\n\n\nch03.check_f(my_f)"
EXERCISE_2 = "### BEGIN SOLUTION\nanswer = 4\n### END SOLUTION\nch03.check_answer(answer)"


def test_exercises_become_exercise_and_folded_solution_blocks():
    nb = _notebook(
        ("md", "# 03 Title"),
        ("code", "x = 1"),
        ("md", "## Summary\n\n- a point\n\n## Exercises\n\nTwo short ones.\n\n1. Write `my_f`,\n   the double.\n2. Find the answer."),
        ("code", EXERCISE_1),
        ("code", EXERCISE_2),
    )
    nb.cells[3].outputs = [nbformat.v4.new_output("stream", text="ch03.check_f: passed\n")]
    out = book.exercise_blocks(nb, "ch03")
    kinds = [c.cell_type for c in out.cells]
    assert kinds == ["markdown", "code", "markdown"] + ["markdown", "markdown", "code", "markdown"] * 2
    assert out.cells[2].source == "## Summary\n\n- a point\n\n## Exercises\n\nTwo short ones."
    assert out.cells[3].source == (
        ":::{exercise} 03.1 · `my_f`\n:label: ch03-ex1\n:nonumber:\n\nWrite `my_f`,\nthe double.\n\n"
        "```python\ndef my_f(x):\n    raise NotImplementedError  # YOUR CODE HERE\n\n\nch03.check_f(my_f)\n```\n:::"
    )
    assert out.cells[4].source == "```{solution-start} ch03-ex1\n:class: dropdown\n```"
    assert out.cells[5].source == "def my_f(x):\n    return 2 * x\n\n\nch03.check_f(my_f)"
    assert out.cells[5].outputs[0]["text"] == "ch03.check_f: passed\n"
    assert out.cells[6].source == "```{solution-end}\n```"
    assert out.cells[7].source.startswith(":::{exercise} 03.2\n:label: ch03-ex2\n:nonumber:\n\nFind the answer.\n\n```python\nraise NotImpl")
    assert out.cells[9].source == "answer = 4\nch03.check_answer(answer)"


def test_prompts_between_exercises_and_the_fallback():
    nb = _notebook(
        ("md", "## Exercises\n\n**1.** First prompt."),
        ("code", EXERCISE_1),
        ("md", "**2.** Second prompt."),
        ("code", EXERCISE_2),
    )
    out = book.exercise_blocks(nb, "ch03")
    assert [c.source.split("\n")[0] for c in out.cells if c.cell_type == "markdown"][:2] == ["## Exercises", ":::{exercise} 03.1 · `my_f`"]
    assert "First prompt." in out.cells[1].source and "Second prompt." in out.cells[5].source
    # one numbered item for two exercises: the markdown stays, the exercises show only their code
    nb = _notebook(("md", "## Exercises\n\n1. Only one item."), ("code", EXERCISE_1), ("code", EXERCISE_2))
    out = book.exercise_blocks(nb, "ch03")
    assert out.cells[0].source == "## Exercises\n\n1. Only one item."
    assert out.cells[1].source.startswith(":::{exercise} 03.1 · `my_f`\n:label: ch03-ex1\n:nonumber:\n\n```python\n")


def test_fences_outgrow_their_content():
    code = "s = '''\n```\n:::\n'''"
    cell = book._exercise_cell("ch03-ex1", "03.1", "", code, None)
    assert cell.source.startswith("::::{exercise} 03.1\n") and cell.source.endswith("\n::::")
    assert "````python\n" + code + "\n````" in cell.source


def test_book_files():
    config = yaml.safe_load((BOOK / "_config.yml").read_text())
    assert config["execute"]["execute_notebooks"] == "off"  # dacsac-lite book executes the chapters itself
    assert "sphinx_exercise" in config["sphinx"]["extra_extensions"]
    toc = yaml.safe_load((BOOK / "_toc.yml").read_text())
    assert toc["root"] == "intro" and toc["parts"][0]["chapters"] == [{"glob": "chapters/*"}]
    assert (BOOK / "build.sh").stat().st_mode & 0o111, "book/build.sh must be executable"
    assert "chapters/" in (BOOK / ".gitignore").read_text().split()


def test_chapter_map_lists_every_chapter():
    intro = (BOOK / "intro.md").read_text()
    mapped = set(re.findall(r"\]\(chapters/([0-9]{2}_\w+)\)", intro))
    assert mapped == {p.stem for p in CHAPTERS}, (
        f"intro.md's chapter map is out of date: missing {sorted({p.stem for p in CHAPTERS} - mapped)}, "
        f"no such chapter {sorted(mapped - {p.stem for p in CHAPTERS})}"
    )


class _Outputs(html.parser.HTMLParser):
    """Text of every `cell_output` element of a page (and of those inside folded solutions), and the ids of
    its exercise and solution blocks."""

    def __init__(self) -> None:
        super().__init__()
        self.outputs: list[str] = []
        self.solution_outputs: list[str] = []
        self.exercises: list[str] = []
        self.solutions: list[str] = []
        self._output_depth = 0  # open divs inside the current cell_output (0: not in one)
        self._solution_depth = 0  # open divs inside the current solution block

    def handle_starttag(self, tag, attrs):
        if tag != "div":
            return
        classes = (dict(attrs).get("class") or "").split()
        if "exercise" in classes:
            self.exercises.append(dict(attrs).get("id", ""))
        if self._solution_depth:
            self._solution_depth += 1
        elif "solution" in classes and "dropdown" in classes:
            self.solutions.append(dict(attrs).get("id", ""))
            self._solution_depth = 1
        if self._output_depth:
            self._output_depth += 1
        elif "cell_output" in classes:
            self._output_depth = 1
            self.outputs.append("")
            if self._solution_depth:
                self.solution_outputs.append("")

    def handle_endtag(self, tag):
        if tag == "div":
            self._output_depth -= bool(self._output_depth)
            self._solution_depth -= bool(self._solution_depth)

    def handle_data(self, data):
        if self._output_depth:
            self.outputs[-1] += data
            if self._solution_depth:
                self.solution_outputs[-1] += data


DEPARTING = ("05_csac", "06_losses", "07_training", "08_evaluation")
DEPARTURE_BOX = ":::{admonition} Where this departs from the paper"


def test_chapters_that_depart_from_the_paper_say_so_in_a_box():
    for chapter in CHAPTERS:
        cells = nbformat.read(chapter, as_version=4).cells
        boxes = [c for c in cells if c.cell_type == "markdown" and DEPARTURE_BOX in c.source]
        if chapter.stem in DEPARTING:
            assert len(boxes) == 1, f"{chapter.name}: {len(boxes)} departure boxes, want one"
            assert ":class: warning" in boxes[0].source and re.search(r"\d", boxes[0].source), chapter.name


def test_no_reference_to_files_outside_the_repository():
    for path in CHAPTERS + [BOOK / "intro.md"]:
        assert "DESIGN §" not in path.read_text(), f"{path.name} points to DESIGN, a file outside the repository"


def test_text_tables_become_html_tables():
    from dacsac_lite.eval.cli import format_table

    table = format_table(["Data (objects)", "box alone", "CSAC, true motion"], [["moving cars (52)", "0.779", "0.759"],
                                                                                ["paper", "--", "0.813 (after reg.)"]])
    nb = _notebook(("code", "print(...)"))
    nb.cells[0].outputs = [nbformat.v4.new_output("stream", text=f"Mean IoU\n{table}\nratio 1.54\n")]
    out = book.text_tables(nb).cells[0].outputs
    assert [o.output_type for o in out] == ["display_data"] * 3  # in order: the book merges a cell's streams
    assert out[0].data == {"text/plain": "Mean IoU\n"} and out[2].data == {"text/plain": "ratio 1.54\n"}
    assert out[1].data["text/plain"] == table + "\n"
    rows = re.findall(r"<tr>(.*?)</tr>", out[1].data["text/html"])
    assert [re.findall(r"<t[hd]>(.*?)</t[hd]>", r) for r in rows] == [
        ["Data (objects)", "box alone", "CSAC, true motion"], ["moving cars (52)", "0.779", "0.759"],
        ["paper", "--", "0.813 (after reg.)"]]
    plain = nbformat.v4.new_output("stream", text="no table here\n----------\n")
    nb.cells[0].outputs = [plain]
    assert book.text_tables(nb).cells[0].outputs[0].text == "no table here\n----------\n"


def test_widgets_become_text_and_the_widget_state_goes():
    def view(model_id, text):
        return nbformat.v4.new_output("display_data", data={
            "text/plain": text, book.WIDGET_VIEW: {"version_major": 2, "version_minor": 0, "model_id": model_id}})

    nb = _notebook(("code", "show_static()"), ("code", "sliders.live(draw, controls)"), ("code", "trainer.fit()"))
    nb.cells[0].outputs = [nbformat.v4.new_output("stream", text="IoU 0.42\n"),
                           nbformat.v4.new_output("display_data", data={"image/png": "iVBOR"})]
    nb.cells[1].outputs = [view("live", "interactive(children=(FloatSlider(value=30.0),))")]
    nb.cells[2].outputs = [view("bar", "phase 1:   0%|          | 0/4 [00:00<?, ?it/s]")]  # tqdm: its first state
    state = {  # a tqdm bar at its end: HBox(HTML, FloatProgress, HTML)
        "live": {"model_name": "VBoxModel", "state": {"_dom_classes": ["widget-interact"], "children": []}},
        "bar": {"model_name": "HBoxModel", "state": {"children": ["IPY_MODEL_l", "IPY_MODEL_p", "IPY_MODEL_r"]}},
        "l": {"model_name": "HTMLModel", "state": {"value": "phase\u20071:\u2007100%"}},
        "p": {"model_name": "FloatProgressModel", "state": {"min": 0.0, "max": 4.0, "value": 4.0}},
        "r": {"model_name": "HTMLModel", "state": {"value": "\u20074/4\u2007[00:03&lt;00:00]"}},
    }
    nb.metadata["widgets"] = {book.WIDGET_STATE: {"state": state, "version_major": 2, "version_minor": 0}}
    out = book.widget_notes(nb)
    assert [o.output_type for o in out.cells[0].outputs] == ["stream", "display_data"]  # the static figure stays
    (note,) = out.cells[1].outputs
    assert note.data["text/markdown"] == book.WIDGET_NOTE and book.WIDGET_VIEW not in note.data
    (bar,) = out.cells[2].outputs
    assert bar.data == {"text/plain": "phase 1: 100%|##########| 4/4 [00:03<00:00]"}
    assert "widgets" not in out.metadata  # no state: myst-nb loads no widget manager from a CDN
    nbformat.validate(out)


def test_figures_record_their_smallest_font(monkeypatch, tmp_path):
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.backend_bases import FigureCanvasBase
    from matplotlib.backends.backend_agg import RendererAgg

    monkeypatch.setattr(RendererAgg, "draw_text", RendererAgg.draw_text)  # put back after the test
    monkeypatch.setattr(FigureCanvasBase, "print_figure", FigureCanvasBase.print_figure)
    book.record_figure_fonts()
    fig, ax = plt.subplots(figsize=(4, 2))
    ax.set_title("a title", fontsize=12)
    ax.text(0.5, 0.5, "tiny", fontsize=5)
    ax.set_xticks([])
    ax.set_yticks([])
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=50)
    fig.savefig(tmp_path / "f.png", dpi=50)
    fig.savefig(tmp_path / "g.png")  # savefig.dpi "figure": the figure's own
    plt.close(fig)
    for png in (buffer.getvalue(), (tmp_path / "f.png").read_bytes()):
        assert book.figure_fonts(png) == {"min_pt": 5.0, "text": "tiny", "dpi": 50.0}
        assert png.startswith(b"\x89PNG") and png.endswith(b"IEND\xaeB`\x82")
    assert book.figure_fonts((tmp_path / "g.png").read_bytes())["dpi"] == fig.dpi
    # a figure 14 in wide shrinks to the page's column: its 10 pt title shows at about 5 pt; 6 in wide it stays
    for width, small in ((14, True), (6, False)):
        fig, ax = plt.subplots(figsize=(width, 1.5))
        ax.set_title("a title", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=200)  # as IPython's retina PNG of a 100-dpi figure
        plt.close(fig)
        png = buffer.getvalue()
        nb = _notebook(("code", "plt.show()"))
        nb.cells[0].outputs = [nbformat.v4.new_output("display_data", data={"image/png": base64.b64encode(png).decode()},
                                                      metadata={"image/png": {"width": _png_width(png) // 2}})]
        nbformat.write(nb, tmp_path / "00_test.ipynb")
        assert bool(small_figure_fonts(tmp_path / "00_test.ipynb")) == small, width
    assert book.figure_fonts(base64.b64decode(  # a PNG from elsewhere: no record
        "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAAAAAA6fptVAAAACklEQVR4nGNgAAAAAgABSK+kcQAAAABJRU5ErkJggg==")) is None


# --- the built book --------------------------------------------------------------------------------------------

VIEWPORT = (1280, 800)  # a laptop screen; the text column of the theme is then 688 px wide
COLUMN_PX = 688  # the column at VIEWPORT (measured by `_measure` when Chromium is there)
MIN_FONT_PT = 8.0  # no text of a figure smaller than this on the page (CSS pt: 1/72 in at 96 px per in)
RAW_TABLE = re.compile(r"\|\s*:?-{3,}:?\s*\|")  # the rule line of a markdown table
RAW_FENCE = re.compile(r"(?m)^\s*(?::::*|```+)\s*\{[a-z-]+\}")  # a MyST directive that was not parsed

needs_book = pytest.mark.skipif(os.environ.get("DACSAC_BOOK") != "1", reason="builds the whole book: set DACSAC_BOOK=1")


@pytest.fixture(scope="module")
def html_dir() -> Path:
    pytest.importorskip("nbclient")
    if os.environ.get("DACSAC_BOOK_REUSE") == "1" and (BOOK / "_build" / "html" / "index.html").is_file():
        return BOOK / "_build" / "html"
    start = time.perf_counter()
    built = book.build_book(BOOK, ROOT / "notebooks", fast=True, timeout=600)  # fast chapters: under 90 s each
    print(f"book build: {time.perf_counter() - start:.1f} s")
    return built


class _Text(html.parser.HTMLParser):
    """The text of a page outside <pre>, <code>, <script>, <style> and MathJax (what reads as prose)."""

    SKIP = {"pre", "code", "script", "style", "textarea"}

    def __init__(self) -> None:
        super().__init__()
        self.parts: list[str] = []
        self._skip = 0

    def handle_starttag(self, tag, attrs):
        self._skip += tag in self.SKIP

    def handle_endtag(self, tag):
        self._skip -= tag in self.SKIP and self._skip > 0

    def handle_data(self, data):
        if not self._skip:
            self.parts.append(data)


def _png_width(png: bytes) -> int:
    return struct.unpack(">I", png[16:20])[0]


def small_figure_fonts(chapter: Path, column_px: float = COLUMN_PX) -> list[str]:
    """The figures of a built chapter (book/chapters/NN_*.ipynb) whose smallest font shows under MIN_FONT_PT.

    A figure is shown at its natural width (the width IPython gives a retina PNG) or shrunk to the text
    column; its text shrinks with it: on the page a font of f points drawn at dpi is
    `f * shown_px * dpi / (96 * png_width)` CSS points.
    """
    small = []
    for i, cell in enumerate(nbformat.read(chapter, as_version=4).cells):
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            if "image/png" not in data:
                continue
            png = base64.b64decode(data["image/png"])
            fonts = book.figure_fonts(png)
            assert fonts is not None, f"{chapter.name} cell {i}: a figure without the font record of the book build"
            natural = out.get("metadata", {}).get("image/png", {}).get("width") or _png_width(png)
            shown = min(natural, column_px)
            pt = fonts["min_pt"] * shown * fonts["dpi"] / (96 * _png_width(png))
            if pt < MIN_FONT_PT:
                small.append(f"{chapter.name} cell {i} ({cell.get('id')}): {fonts['text']!r} at {pt:.1f} pt "
                             f"({fonts['min_pt']:g} pt in a figure {_png_width(png) / fonts['dpi']:.1f} in wide)")
    return small


@needs_book
def test_book_builds_offline_with_every_chapter_and_no_error(html_dir):
    assert (html_dir / "index.html").is_file() and (html_dir / "intro.html").is_file()
    assert (html_dir / "_static" / "mathjax" / "tex-chtml.js").is_file(), "MathJax is not copied into the book"
    for chapter in CHAPTERS:
        page = html_dir / "chapters" / f"{chapter.stem}.html"
        assert page.is_file(), f"no page for {chapter.name}"
        text = page.read_text()
        parsed = _Outputs()
        parsed.feed(text)
        assert parsed.outputs, f"{page.name} shows no cell output: was {chapter.name} executed?"
        assert "Traceback (most recent call last)" not in text and 'class="output traceback' not in text, page.name
        errors = [o for o in parsed.outputs if re.search(r"\b\w*Error\b", o)]
        assert not errors, f"{page.name} shows an error in an output: {errors[0][:500]}"
        count = sum(is_exercise(c) for c in nbformat.read(chapter, as_version=4).cells)
        assert len(parsed.exercises) == count, f"{page.name}: {len(parsed.exercises)} exercise blocks, {count} exercises"
        assert len(parsed.solutions) == count, f"{page.name}: {len(parsed.solutions)} folded solutions, {count} exercises"
        passed = [o for o in parsed.solution_outputs if "passed" in o]
        assert len(passed) == count, f"{page.name}: {len(passed)} of {count} folded solutions show their check's pass line"


def prose_problems(name: str, page_html: str) -> list[str]:
    """Markdown tables and MyST directives left as raw text in the prose of a page."""
    parser = _Text()
    parser.feed(page_html)
    prose = "".join(parser.parts)
    return ([f"{name}: a markdown table left as text: {m.group(0)!r}" for m in RAW_TABLE.finditer(prose)]
            + [f"{name}: a MyST directive left as text: {m.group(0)!r}" for m in RAW_FENCE.finditer(prose)])


@needs_book
def test_built_book_has_no_raw_markdown_and_no_tiny_figure_text(html_dir):
    problems = []
    for chapter in CHAPTERS:
        page = html_dir / "chapters" / f"{chapter.stem}.html"
        problems += prose_problems(page.name, page.read_text())
        problems += small_figure_fonts(BOOK / "chapters" / chapter.name)
    assert not problems, "\n".join(problems)


WIDGET_TRACES = re.compile(r"html-manager|embed-amd|widget-view\+json|widget-state\+json")  # views, their state, the CDN
LIVE_WIDGET = re.compile(r"\b(?:sliders\.live|widgets\.interact|widgets\.interactive|interact)\(")
NOTE_TEXT = "this cell shows sliders that redraw the figure"  # in book.WIDGET_NOTE


@needs_book
def test_built_book_shows_sliders_as_static_figures_and_no_empty_widget_area(html_dir):
    assert NOTE_TEXT in book.WIDGET_NOTE
    problems = []
    for chapter in CHAPTERS:
        page = (html_dir / "chapters" / f"{chapter.stem}.html").read_text()
        found = WIDGET_TRACES.search(page)
        if found:
            problems.append(f"{chapter.stem}: {found.group(0)!r} on the page, a widget area that stays empty offline")
        cells = [c for c in nbformat.read(BOOK / "chapters" / chapter.name, as_version=4).cells if c.cell_type == "code"]
        live = sum(bool(LIVE_WIDGET.search(c.source)) for c in cells)
        parser = _Outputs()
        parser.feed(page)
        notes = sum(NOTE_TEXT in " ".join(o.split()) for o in parser.outputs)
        if notes != live:
            problems.append(f"{chapter.stem}: {live} live widgets, {notes} notes in their place")
        for c in cells:
            if "sliders.render_states(" in c.source and not any("image/png" in o.get("data", {}) for o in c.outputs):
                problems.append(f"{chapter.stem} cell {c.get('id')}: render_states drew no figure")
    assert not problems, "\n".join(problems)


MEASURE_JS = r"""
window.addEventListener("load", function () {
  var ready = (window.MathJax && MathJax.startup && MathJax.startup.promise) || Promise.resolve();
  ready.then(function () { setTimeout(function () {
    var art = document.querySelector("article.bd-article") || document.body;
    var cs = getComputedStyle(art), ar = art.getBoundingClientRect();
    var right = ar.right - parseFloat(cs.paddingRight), left = ar.left + parseFloat(cs.paddingLeft);
    var out = {column: right - left, math: [], tables: [], pres: []};
    function words(el) { return (el.textContent || "").replace(/\s+/g, " ").trim().slice(0, 90); }
    document.querySelectorAll('mjx-container[display="true"]').forEach(function (el) {
      var m = el.querySelector("mjx-math") || el, r = el.getBoundingClientRect();
      var mml = el.querySelector("mjx-assistive-mml");
      out.math.push({width: m.getBoundingClientRect().width, room: Math.min(r.width, right - r.left),
                     text: words(mml || el)});
    });
    art.querySelectorAll("table").forEach(function (el) {
      var r = el.getBoundingClientRect();
      out.tables.push({width: r.width, past: r.right - right, text: words(el)});
    });
    art.querySelectorAll(".cell_output pre").forEach(function (el) {
      var probe = document.createElement("span");
      probe.textContent = "0000000000";
      el.appendChild(probe);
      var charWidth = probe.getBoundingClientRect().width / 10;
      el.removeChild(probe);
      // a table printed as text: a rule of dashes, or 3+ lines of columns (2+ gaps of 2+ spaces); it must fit
      // unwrapped (the book wraps printed lines at the page's edge, which would break its columns)
      var lines = el.textContent.split("\n"), rows = lines.filter(function (l) { return /\S {2,}\S+ {2,}\S/.test(l); });
      var table = lines.filter(function (l) { return /^-{8,}$/.test(l); }).concat(rows.length >= 3 ? rows : []);
      var widest = Math.max.apply(null, [0].concat(table.map(function (l) { return l.length; })));
      out.pres.push({scroll: el.scrollWidth, client: el.clientWidth, table: widest * charWidth, text: words(el)});
    });
    var pre = document.createElement("pre");
    pre.id = "dacsac-measure";
    pre.textContent = JSON.stringify(out);
    document.body.appendChild(pre);
  }, 200); });
});
"""


def _chromium() -> str | None:
    return next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)


def _measure(page: Path, browser: str) -> dict:
    """Open `page` (a copy with MEASURE_JS) in headless Chromium at VIEWPORT and return what the script measured."""
    copy = page.with_name(f".measure_{page.name}")
    copy.write_text(page.read_text().replace("</body>", f"<script>{MEASURE_JS}</script></body>"))
    try:
        dom = subprocess.run(
            [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
             f"--window-size={VIEWPORT[0]},{VIEWPORT[1]}", "--virtual-time-budget=60000", "--dump-dom", copy.as_uri()],
            capture_output=True, text=True, timeout=180).stdout
    finally:
        copy.unlink()
    found = re.search(r'<pre id="dacsac-measure"[^>]*>(.*?)</pre>', dom, re.S)
    assert found, f"{page.name}: the measuring script did not run"
    return json.loads(html.unescape(found.group(1)))


def browser_problems(page: Path, browser: str) -> list[str]:
    """What does not fit the text column of `page` at VIEWPORT: equations, tables, printed output."""
    m = _measure(page, browser)
    assert abs(m["column"] - COLUMN_PX) < 80, f"{page.name}: text column {m['column']:.0f} px at {VIEWPORT}"
    return ([f"{page.name}: equation {e['width']:.0f} px wide in {e['room']:.0f} px: {e['text']}"
             for e in m["math"] if e["width"] > e["room"] + 1]
            + [f"{page.name}: table {t['width']:.0f} px wide, {t['past']:.0f} px past the column: {t['text']}"
               for t in m["tables"] if t["past"] > 1]
            + [f"{page.name}: printed output {p['scroll']} px wide in {p['client']} px: {p['text']}"
               for p in m["pres"] if p["scroll"] > p["client"] + 1]
            + [f"{page.name}: a table printed as text, {p['table']:.0f} px wide in {p['client']} px: {p['text']}"
               for p in m["pres"] if p["table"] > p["client"] + 1])


@needs_book
def test_built_book_fits_the_page_in_a_browser(html_dir):
    browser = _chromium()
    if browser is None:
        pytest.skip("no headless Chromium (chromium) on the PATH")
    problems = []
    for chapter in CHAPTERS:
        page = html_dir / "chapters" / f"{chapter.stem}.html"
        problems += browser_problems(page, browser)
        problems += small_figure_fonts(BOOK / "chapters" / chapter.name, _measure(page, browser)["column"])
    assert not problems, "\n".join(problems)


# the faults issue 19 found, put back into a built page: each check must name its fault
FAULTS = {
    "raw table": '<p>| phase | tasks | trains |\n|---|---|---|\n| 1 | depth, ego | {theta, omega, phi} |</p>',
    "wide equation": ('<div class="math notranslate nohighlight">\\[\\mathcal{L}^{p_1} = \\lambda_p \\mathcal{L}_p + '
                      '\\lambda_g \\mathcal{L}_g + \\lambda_s \\mathcal{L}_s + \\lambda_h \\mathcal{L}_h, \\qquad '
                      '\\mathcal{L}^{p_2} = \\lambda_{mr} \\mathcal{L}_{mr} + \\lambda_{ms} \\mathcal{L}_{ms} + '
                      '\\lambda_{mp} \\mathcal{L}_{mp} + \\lambda_{mc} \\mathcal{L}_{mc} + \\lambda_{mc} '
                      '\\mathcal{L}_{mc}.\\]</div>'),
    "wide table": ("<table><tr>" + "".join(f"<th>a&nbsp;long&nbsp;column&nbsp;header&nbsp;{i}</th>" for i in range(8))
                   + "</tr></table>"),
    "text table": ('<div class="cell_output"><div class="output stream"><pre>'
                   + "\n".join(["  ".join(f"{w:>12}" for w in ("Method", "box alone", "Otsu", "CSAC", "CSAC, true", "x", "y"))]
                                + ["-" * 96] + ["  ".join(f"{v:>12}" for v in ("moving cars",) + ("0.779",) * 6)] * 2)
                   + "</pre></div></div>"),
}


@needs_book
def test_the_page_checks_catch_the_faults_of_issue_19(html_dir, tmp_path):
    page = html_dir / "chapters" / "07_training.html"
    text = page.read_text()
    anchor = text.index("</h1>", text.index('<article class="bd-article"')) + len("</h1>")  # the page's own title
    broken = page.with_name("_faults_07_training.html")
    broken.write_text(text[:anchor] + "".join(FAULTS.values()) + text[anchor:])
    try:
        assert any("markdown table left as text" in p for p in prose_problems(broken.name, broken.read_text()))
        browser = _chromium()
        if browser is None:
            pytest.skip("no headless Chromium (chromium) on the PATH")
        found = browser_problems(broken, browser)
    finally:
        broken.unlink()
    for kind in (": equation ", ": table ", ": a table printed as text,"):
        assert any(kind in p for p in found), f"no{kind!r} problem found in {found}"


def test_a_chapter_that_times_out_runs_again_in_a_new_kernel(tmp_path):
    """A kernel that never answers (a rare jupyter_client hang) costs one timeout, not the build: the first run's
    cell sleeps past the timeout, the second's finishes; a chapter that times out every time raises naming it."""
    pytest.importorskip("nbclient")
    marker = tmp_path / "first_run_done"
    cell = (f"import pathlib, time\nm = pathlib.Path({str(marker)!r})\n"
            "if not m.exists():\n    m.touch()\n    time.sleep(60)\nprint('finished')")
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(cell)])
    path = tmp_path / "01_sleepy.ipynb"
    nbformat.write(nb, path)
    ran = book.execute_chapter(path, fast=True, timeout=3)
    assert marker.exists() and "finished" in ran.cells[0].outputs[0]["text"]
    marker.unlink()
    with pytest.raises(RuntimeError, match=r"01_sleepy.ipynb: a cell ran past 3 s on each of 1 run"):
        book.execute_chapter(path, fast=True, timeout=3, attempts=1)
