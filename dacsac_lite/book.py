"""`dacsac-lite book`: the chapters as a Jupyter Book (1.x), built offline into `book/_build/html`.

1. Every chapter `notebooks/NN_*.ipynb` is executed top to bottom with its solutions (nbclient, working
   directory `notebooks/`, figures inline); an error stops the build and names the chapter and cell.
2. Its exercises become `sphinx-exercise` blocks (`exercise_blocks`): each exercise shows its prompt
   (the numbered item of the chapter's "Exercises" section) and the student's code (solution replaced
   by `raise NotImplementedError`, as `dacsac-lite classroom student` writes it); the executed solution
   cell follows in a folded `solution` block. The result goes to `book/chapters/` (generated, not
   committed), which `book/_toc.yml` includes by a glob.
3. Tables printed as text (`eval.cli.format_table`: a header, a rule of dashes, right-aligned columns) become
   HTML tables (`text_tables`), which wrap to the page instead of running off it.
4. Widgets (ipywidgets) become text (`widget_notes`): a page needs the JavaScript widget manager to draw them,
   which jupyter-book would load from a CDN, so offline their area would stay empty. A live widget (sliders)
   becomes a note: the chapters show chosen settings of their sliders as static figures next to them
   (`dacsac_lite.sliders`). A progress bar becomes the text of its last state.
5. `jupyter-book build book/` renders the pages (no execution at that step, no network).

Every PNG figure of the build carries, in a `dacsac-fonts` text chunk, the smallest font it draws (points) and
its dpi (`record_figure_fonts`, installed in the chapters' kernels), so the book test can check the size at
which a figure's text appears on the page (`figure_fonts`).

`--fast` executes with DACSAC_FAST=1 (the small sizes CI uses), as the book test does.
"""

from __future__ import annotations

import argparse
import ast
import copy
import html
import json
import os
import re
import struct
import subprocess
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from dacsac_lite.classroom import is_exercise, solution_source, strip_solutions

if TYPE_CHECKING:  # nbformat and nbclient come with the book extra; imported where used (the CLI loads every module)
    import nbformat

ROOT = Path(__file__).resolve().parents[1]
BOOK_DIR = ROOT / "book"
NOTEBOOK_DIR = ROOT / "notebooks"
CHAPTER_GLOB = "[0-9][0-9]_*.ipynb"
INLINE_BACKEND = "module://matplotlib_inline.backend_inline"  # figures as PNG outputs, whatever MPLBACKEND says
RETINA = "--InlineBackend.figure_formats=retina"  # PNGs at twice the resolution: small labels stay legible
FONT_HOOK = "--IPKernelApp.exec_lines=import dacsac_lite.book as _book; _book.record_figure_fonts()"
FONT_CHUNK = "dacsac-fonts"  # PNG tEXt key: {"min_pt": smallest font drawn, "text": its text, "dpi": the PNG's dpi}
_HEADING = re.compile(r"^#{1,6}[ \t]+Exercises[ \t]*$", re.M)
_ITEM = re.compile(r"^(?:\*\*(\d+)\.\*\*|(\d+)\.)[ \t]+", re.M)  # "1. text" or "**1.** text" at a line start


@dataclass
class ChapterBuild:
    """One chapter of the book: where it came from, where it went, how long its execution took."""

    source: Path
    output: Path
    seconds: float
    exercises: int


def chapter_paths(notebook_dir: Path = NOTEBOOK_DIR) -> list[Path]:
    """The chapters `NN_*.ipynb` of `notebook_dir`, in order."""
    paths = sorted(Path(notebook_dir).glob(CHAPTER_GLOB))
    if not paths:
        raise FileNotFoundError(f"no chapters ({CHAPTER_GLOB}) in {notebook_dir}")
    return paths


def execute_chapter(path: Path, fast: bool, timeout: int, attempts: int = 2) -> nbformat.NotebookNode:
    """Run a chapter top to bottom in a fresh kernel (cwd = its folder); errors raise naming chapter and cell.

    A cell that runs past `timeout` seconds starts the chapter again in a new kernel, up to `attempts` runs in
    all: now and then a kernel goes idle without sending the reply its client waits for (a rare jupyter_client
    hang, seen twice in this project's CI on a loaded machine), and a second kernel does not. A chapter that
    is really too slow times out every time and raises naming it.
    """
    import nbformat
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError, CellTimeoutError

    if attempts < 1:
        raise ValueError(f"attempts must be >= 1, got {attempts}")
    env = dict(os.environ, MPLBACKEND=INLINE_BACKEND)
    env.pop("DACSAC_FAST", None)
    if fast:
        env["DACSAC_FAST"] = "1"
    attempt = 0
    while True:
        attempt += 1
        nb = nbformat.read(path, as_version=4)
        client = NotebookClient(nb, timeout=timeout, kernel_name="python3",
                                resources={"metadata": {"path": str(path.parent)}}, extra_arguments=[RETINA, FONT_HOOK])
        try:
            client.execute(env=env)
            return nb
        except CellExecutionError as err:
            failed = next((i for i, c in enumerate(nb.cells) if any(o.get("output_type") == "error" for o in c.get("outputs", []))), "?")
            raise RuntimeError(f"{path.name}: cell {failed} raised {err.ename}: {err.evalue}") from err
        except CellTimeoutError as err:
            if attempt == attempts:
                raise RuntimeError(f"{path.name}: a cell ran past {timeout} s on each of {attempts} run(s)") from err
            print(f"{path.name}: a cell ran past {timeout} s; running the chapter again in a new kernel", flush=True)


def _png_with_text(png: bytes, key: str, value: str) -> bytes:
    """`png` with a tEXt chunk `key`=`value` inserted before its IEND chunk (the last 12 bytes)."""
    data = key.encode("latin-1") + b"\0" + value.encode("latin-1", "replace")
    chunk = struct.pack(">I", len(data)) + b"tEXt" + data + struct.pack(">I", zlib.crc32(b"tEXt" + data))
    return png[:-12] + chunk + png[-12:]


def figure_fonts(png: bytes) -> dict | None:
    """The `dacsac-fonts` record of a PNG written under `record_figure_fonts` (None for any other PNG)."""
    pos = 8
    while pos + 8 <= len(png):
        length, kind = struct.unpack(">I4s", png[pos : pos + 8])
        if kind == b"tEXt":
            key, _, value = png[pos + 8 : pos + 8 + length].partition(b"\0")
            if key.decode("latin-1") == FONT_CHUNK:
                return json.loads(value.decode("latin-1"))
        pos += 12 + length
    return None


def record_figure_fonts() -> None:
    """Make every PNG that matplotlib's Agg canvas prints carry the smallest font it drew (`FONT_CHUNK`).

    Runs in the kernel of each chapter of the book build: Agg's `draw_text` notes the size of every text it
    draws (titles, labels, tick labels, legends, colour bars) while a figure is printed, and the PNG gets the
    minimum and its dpi, so the font as the page shows it can be computed from the displayed width alone.
    """
    import io

    from matplotlib.backend_bases import FigureCanvasBase
    from matplotlib.backends.backend_agg import RendererAgg

    if getattr(FigureCanvasBase.print_figure, "_records_fonts", False):
        return
    drawn: list[tuple[float, str]] = []
    draw_text, print_figure = RendererAgg.draw_text, FigureCanvasBase.print_figure

    def noting_draw_text(self, gc, x, y, s, prop, angle, ismath=False, mtext=None):
        if str(s).strip():
            drawn.append((float(prop.get_size_in_points()), str(s)))
        return draw_text(self, gc, x, y, s, prop, angle, ismath=ismath, mtext=mtext)

    def noting_print_figure(self, filename, *args, **kwargs):
        fmt = kwargs.get("format") or (Path(filename).suffix[1:] if isinstance(filename, (str, Path)) else "png")
        if str(fmt).lower() != "png":
            return print_figure(self, filename, *args, **kwargs)
        del drawn[:]
        buffer = io.BytesIO()
        result = print_figure(self, buffer, *args, **kwargs)
        png = buffer.getvalue()
        if drawn:
            size, text = min(drawn)
            dpi = kwargs.get("dpi")
            dpi = float(dpi if isinstance(dpi, (int, float)) else getattr(self.figure, "_original_dpi", self.figure.dpi))
            png = _png_with_text(png, FONT_CHUNK, json.dumps({"min_pt": size, "text": text[:60], "dpi": dpi}))
        if hasattr(filename, "write"):
            filename.write(png)
        else:
            Path(filename).write_bytes(png)
        return result

    noting_print_figure._records_fonts = True
    RendererAgg.draw_text, FigureCanvasBase.print_figure = noting_draw_text, noting_print_figure


_RULE = re.compile(r"^-{8,}$")


def _columns(lines: list[str]) -> list[tuple[int, int]] | None:
    """Column spans of a `format_table` block (header and rows): runs of text between gaps of 2+ spaces
    that are blank on every line; None if it does not split into 2+ columns."""
    width = max(len(l) for l in lines)
    blank = [all(i >= len(l) or l[i] == " " for l in lines) for i in range(width)] + [True]
    spans, start = [], None
    for i in range(width + 1):
        gap = blank[i] and (i == width or blank[i + 1] or (i > 0 and blank[i - 1]))
        if not gap and start is None:
            start = i
        elif gap and start is not None:
            spans.append((start, i))
            start = None
    return spans if len(spans) >= 2 else None


def _html_table(lines: list[str]) -> str | None:
    """A `format_table` block (header, rule, rows) as an HTML table, or None if it is not one."""
    rows = [lines[0]] + lines[2:]
    spans = _columns(rows)
    if spans is None:
        return None
    cells = [[html.escape(r[a:b].strip()) for a, b in spans] for r in rows]
    head = "".join(f"<th>{c}</th>" for c in cells[0])
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in cells[1:])
    return f'<table class="dacsac-text-table"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _split_tables(text: str) -> list[tuple[str, ...]]:
    """`text` cut into ("text", text) and ("table", HTML, its text) pieces around its `format_table` blocks."""
    lines = text.split("\n")
    pieces: list[tuple[str, ...]] = []
    pending: list[str] = []
    i = 0
    while i < len(lines):
        if i + 1 < len(lines) and _RULE.match(lines[i + 1]) and len(lines[i + 1]) == len(lines[i].rstrip()) > 0:
            end = i + 2
            while end < len(lines) and len(lines[end]) == len(lines[i + 1]) and not _RULE.match(lines[end]):
                end += 1
            table = _html_table(lines[i:end])
            if table is not None:
                if pending:
                    pieces.append(("text", "\n".join(pending) + "\n"))
                    pending = []
                pieces.append(("table", table, "\n".join(lines[i:end]) + "\n"))
                i = end
                continue
        pending.append(lines[i])
        i += 1
    rest = "\n".join(pending)
    if rest.strip():
        pieces.append(("text", rest))
    return pieces


def text_tables(nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """Every `format_table` block inside a stream output as an HTML table, in place.

    A block is a line followed by a rule of dashes of the same length and the rows after it of that length
    (`format_table` pads every line to the rule). The HTML output keeps the table's text as its text/plain.
    In a cell with a table every printed text becomes a text/plain display output, so that the book's
    merging of a cell's streams (`nb_merge_streams`) cannot move text from after a table to before it.
    """
    import nbformat

    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        split = [_split_tables(o["text"]) if o.get("output_type") == "stream" else None for o in cell.get("outputs", [])]
        if not any(pieces and any(p[0] == "table" for p in pieces) for pieces in split):
            continue
        outputs = []
        for out, pieces in zip(cell.outputs, split):
            if pieces is None:
                outputs.append(out)
                continue
            for piece in pieces:
                data = {"text/plain": piece[1]} if piece[0] == "text" else {"text/html": piece[1], "text/plain": piece[2]}
                outputs.append(nbformat.v4.new_output("display_data", data=data))
        cell.outputs = outputs
    return nb


WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"
WIDGET_STATE = "application/vnd.jupyter.widget-state+json"
WIDGET_NOTE = ("*In JupyterLab (`jupyter lab notebooks/`) this cell shows sliders that redraw the figure. This page is "
               "built offline, without the JavaScript that draws them: the figure above shows chosen settings of them.*")
_TAG = re.compile(r"<[^>]*>")


def _widget_text(state: dict, model_id: str) -> str:
    """The final text of a widget from the notebook's widget state: the text of its labels and HTML, a progress
    bar as `|#####     |`, a box as its children's texts one after the other (a tqdm bar: "phase 1: 100%|...| 4/4")."""
    model = state.get(model_id, {})
    values = model.get("state", {})
    name = model.get("model_name", "")
    if "children" in values:
        return "".join(_widget_text(state, child.replace("IPY_MODEL_", "")) for child in values["children"])
    if "Progress" in name:
        span = (values.get("max", 1.0) - values.get("min", 0.0)) or 1.0
        filled = round(10 * min(max((values.get("value", 0.0) - values.get("min", 0.0)) / span, 0.0), 1.0))
        return "|" + "#" * filled + " " * (10 - filled) + "|"
    value = values.get("value")
    return html.unescape(_TAG.sub("", value)).replace("\u2007", " ") if isinstance(value, str) else ""


def widget_notes(nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """Every widget view (ipywidgets) as text, and the notebook's widget state dropped, in place.

    myst-nb loads the widget manager from a CDN for a notebook that stores widget state and draws each view
    from that state; offline the view is an empty area. So a live widget of `interact` or `sliders.live` (its
    box has the class `widget-interact`) becomes the note `WIDGET_NOTE`, and any other widget (a tqdm progress
    bar) the text of its final state (`_widget_text`; its own text/plain is the state it was first drawn in).
    Without the state, no page loads the widget manager.
    """
    import nbformat

    state = nb.metadata.get("widgets", {}).get(WIDGET_STATE, {}).get("state", {})

    def as_text(out):
        view = out.get("data", {}).get(WIDGET_VIEW)
        if view is None:
            return out
        model = state.get(view.get("model_id"), {})
        interactive = ("widget-interact" in model.get("state", {}).get("_dom_classes", [])
                       or str(out["data"].get("text/plain", "")).startswith("interactive("))
        if interactive:
            return nbformat.v4.new_output("display_data", data={"text/markdown": WIDGET_NOTE, "text/plain": WIDGET_NOTE})
        text = _widget_text(state, view.get("model_id")) or str(out["data"].get("text/plain", ""))
        return nbformat.v4.new_output("display_data", data={"text/plain": text})

    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = [as_text(o) for o in cell.get("outputs", [])]
    nb.metadata.pop("widgets", None)
    return nb


def _fence(text: str, char: str = "`", minimum: int = 3) -> str:
    """A fence of `char` (backtick or colon) longer than any run of it inside `text`."""
    longest = max((len(m) for m in re.findall(re.escape(char) + "+", text)), default=0)
    return char * max(minimum, longest + 1)


def _items(text: str) -> tuple[str, list[str]]:
    """Split markdown into the text before its first numbered item and the items (numbers removed, dedented)."""
    starts = list(_ITEM.finditer(text))
    if not starts:
        return text, []
    items = []
    for m, nxt in zip(starts, starts[1:] + [None]):
        body = text[m.end() : nxt.start() if nxt else len(text)].rstrip()
        first, _, rest = body.partition("\n")
        rest_lines = rest.splitlines()
        indent = min((len(l) - len(l.lstrip()) for l in rest_lines if l.strip()), default=0)
        items.append("\n".join([first] + [l[indent:] for l in rest_lines]).strip())
    return text[: starts[0].start()].rstrip(), items


def _defined_name(source: str) -> str | None:
    """The first function the cell defines (the exercise's name in its title), if any."""
    for node in ast.parse(source).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            return node.name
    return None


def _exercise_cell(label: str, number: str, prompt: str, student_code: str, name: str | None) -> nbformat.NotebookNode:
    """The markdown cell of an exercise block: title ("Exercise (05.1 · `name`)"), label, prompt, the student's code.

    Exercises carry their chapter's number (`:nonumber:` turns off sphinx-exercise's count over the whole book).
    """
    import nbformat

    code_fence = _fence(student_code)
    body = (prompt + "\n\n" if prompt else "") + f"{code_fence}python\n{student_code}\n{code_fence}"
    outer = _fence(body, ":")  # a colon fence: a backtick fence may not carry backticks in its title
    title = f"{number} · `{name}`" if name else number
    return nbformat.v4.new_markdown_cell(f"{outer}{{exercise}} {title}\n:label: {label}\n:nonumber:\n\n{body}\n{outer}")


def exercise_blocks(nb: nbformat.NotebookNode, chapter: str) -> nbformat.NotebookNode:
    """The executed chapter (`chapter` = "chNN") with each exercise cell as a `sphinx-exercise` exercise
    ("Exercise (NN.k · `name`)", label `chNN-exk`) and a folded solution.

    Prompts: the numbered items ("1. ..." or "**1.** ...") in the markdown from the "Exercises" heading
    on; when there is one item per exercise cell, item k moves into exercise k, else the markdown stays
    as it is and the exercises show only their code.
    """
    import nbformat

    cells = nb.cells
    exercises = [i for i, c in enumerate(cells) if is_exercise(c)]
    if not exercises:
        return nb
    heading = next((i for i in range(exercises[0], -1, -1) if cells[i].cell_type == "markdown" and _HEADING.search(cells[i].source)), None)
    section = [i for i in range(heading, exercises[-1]) if cells[i].cell_type == "markdown"] if heading is not None else []
    split = {}
    for i in section:
        text = cells[i].source
        if i == heading:
            m = _HEADING.search(text)
            before, items = _items(text[m.end() :])
            split[i] = (text[: m.end()] + ("\n\n" + before.strip() if before.strip() else ""), items)
        else:
            split[i] = _items(text)
    prompts = [item for i in section for item in split[i][1]]
    use_prompts = len(prompts) == len(exercises)
    out, k = [], 0
    for i, cell in enumerate(cells):
        if use_prompts and i in split:
            if split[i][0].strip():
                out.append(nbformat.v4.new_markdown_cell(split[i][0]))
            continue
        if i not in exercises:
            out.append(cell)
            continue
        k += 1
        label = f"{chapter}-ex{k}"
        prompt = prompts[k - 1] if use_prompts else ""
        out.append(_exercise_cell(label, f"{chapter[2:]}.{k}", prompt, strip_solutions(cell.source), _defined_name(cell.source)))
        out.append(nbformat.v4.new_markdown_cell(f"```{{solution-start}} {label}\n:class: dropdown\n```"))
        solution = copy.deepcopy(cell)
        solution.source = solution_source(cell.source)
        out.append(solution)
        out.append(nbformat.v4.new_markdown_cell("```{solution-end}\n```"))
    book_nb = nbformat.v4.new_notebook(cells=out, metadata=nb.metadata)
    nbformat.validate(book_nb)
    return book_nb


def prepare_chapters(book_dir: Path, notebook_dir: Path, fast: bool, timeout: int) -> list[ChapterBuild]:
    """Execute every chapter and write its book version to `book_dir/chapters/` (old ones removed)."""
    import nbformat

    out_dir = Path(book_dir) / "chapters"
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("*.ipynb"):
        old.unlink()
    built = []
    for path in chapter_paths(notebook_dir):
        start = time.perf_counter()
        nb = execute_chapter(path, fast, timeout)
        seconds = time.perf_counter() - start
        book_nb = exercise_blocks(text_tables(widget_notes(nb)), f"ch{path.name[:2]}")
        nbformat.write(book_nb, out_dir / path.name)
        count = sum(is_exercise(c) for c in nb.cells)
        print(f"{path.name}: executed in {seconds:.1f} s, {count} exercises", flush=True)
        built.append(ChapterBuild(path, out_dir / path.name, seconds, count))
    return built


def build_book(
    book_dir: Path = BOOK_DIR, notebook_dir: Path = NOTEBOOK_DIR, fast: bool = False, timeout: int = 1800
) -> Path:
    """Steps 1-5 of the module docstring -> the folder of the HTML pages (`book_dir/_build/html`)."""
    book_dir = Path(book_dir)
    for name in ("_config.yml", "_toc.yml"):
        if not (book_dir / name).is_file():
            raise FileNotFoundError(f"missing book file: {book_dir / name}")
    start = time.perf_counter()
    chapters = prepare_chapters(book_dir, Path(notebook_dir), fast, timeout)
    executed = time.perf_counter()
    jb = Path(sys.executable).with_name("jupyter-book")
    if not jb.exists():
        raise FileNotFoundError(f"{jb} not found: install the book extra, pip install -e '.[book]' (or run book/build.sh)")
    subprocess.run([str(jb), "build", "--all", "--keep-going", "-W", str(book_dir)], check=True)
    end = time.perf_counter()
    html = book_dir / "_build" / "html"
    print(f"book: {len(chapters)} chapters, {sum(c.exercises for c in chapters)} exercises; execution "
          f"{executed - start:.1f} s, jupyter-book {end - executed:.1f} s, total {end - start:.1f} s -> {html / 'index.html'}")
    return html


def _book_command(args: argparse.Namespace) -> int:
    build_book(args.book_dir, args.notebooks, args.fast, args.timeout)
    return 0


def register(subparsers) -> None:
    """Add `dacsac-lite book`."""
    p = subparsers.add_parser("book", help="execute the chapters and build the Jupyter Book (HTML, offline)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fast", action="store_true", help="execute the chapters with DACSAC_FAST=1 (small, as CI)")
    p.add_argument("--book-dir", type=Path, default=BOOK_DIR, help="the book's folder (with _config.yml, _toc.yml)")
    p.add_argument("--notebooks", type=Path, default=NOTEBOOK_DIR, help="folder of the chapter notebooks")
    p.add_argument("--timeout", type=int, default=1800, help="seconds a single cell may run")
    p.set_defaults(func=_book_command)
