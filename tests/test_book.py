"""The Jupyter Book (`dacsac_lite.book`, `book/`).

The conversion of exercises into sphinx-exercise blocks and the book's files are checked always. The
full build executes every chapter once more (on top of nbval and the classroom test) and runs
jupyter-book; it runs when DACSAC_BOOK=1 (`DACSAC_BOOK=1 python -m pytest tests/test_book.py`) and needs
the book extra (`pip install -e ".[book]"`).
"""

from __future__ import annotations

import html.parser
import os
import re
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


@pytest.mark.skipif(os.environ.get("DACSAC_BOOK") != "1", reason="builds the whole book: set DACSAC_BOOK=1")
def test_book_builds_offline_with_every_chapter_and_no_error():
    pytest.importorskip("nbclient")
    start = time.perf_counter()
    html_dir = book.build_book(BOOK, ROOT / "notebooks", fast=True)
    print(f"book build: {time.perf_counter() - start:.1f} s")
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
