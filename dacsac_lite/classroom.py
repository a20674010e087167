"""Student versions of the chapters (`dacsac-lite classroom student|release`, CLI in `classroom_cli`); grading: `grading`.

Every chapter ends with exercise cells. An exercise cell holds its solution between the lines
`### BEGIN SOLUTION` and `### END SOLUTION`, followed by a call to its self-check
(`dacsac_lite.checks.chNN.check_*`):

    def my_project(points, K):
        ### BEGIN SOLUTION
        ...
        ### END SOLUTION

    ch01.check_project(my_project)

The student version replaces each block, marker lines included, by `raise NotImplementedError` at
the block's indentation (`STUB`) and clears every output; nothing else changes. Run top to bottom, a
student notebook stops at its first exercise with NotImplementedError (raised from inside the
self-check, which calls the student's function) until the student writes the code; the check then
either prints a pass line or says, with an AssertionError, what is wrong.

`release` writes the versions for a graded class: each exercise cell is split into the student's answer cell
(editable, solution stubbed) and its check cell (locked), both with nbgrader cell metadata (schema 3: grade
ids `exNN_k` and `exNN_k_check`, 1 point per exercise, checksums as `nbgrader generate_assignment` computes
them), so nbgrader's tools read them too. `grade` (`dacsac_lite.grading`) runs the students' copies with the
hidden checks.

`wrong` and `expect_rejected` are for whoever writes a check: `expect_rejected(check, wrong(answer))`
hands the check the correct answer with every number shifted by one and asserts that it refuses it.
"""

from __future__ import annotations

import ast
import copy
import functools
import hashlib
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch

if TYPE_CHECKING:  # nbformat comes with the notebook and test extras; imported where used, since the CLI loads every module
    import nbformat

BEGIN = "### BEGIN SOLUTION"
END = "### END SOLUTION"
STUB = "raise NotImplementedError  # YOUR CODE HERE"
CHECK_SUFFIX = "_check"  # grade id of an exercise's check cell: the answer cell's grade id + this
POINTS = 1.0  # points of each exercise


def solution_blocks(source: str) -> list[tuple[int, int]]:
    """(first, last) line numbers (0-based, inclusive) of every BEGIN..END block of a cell's source.

    Markers must stand alone on their line (indentation aside), in pairs, not nested.
    """
    blocks, start = [], None
    for i, line in enumerate(source.splitlines()):
        marker = line.strip()
        if marker == BEGIN:
            if start is not None:
                raise ValueError(f"line {i + 1}: {BEGIN!r} inside the block opened on line {start + 1}")
            start = i
        elif marker == END:
            if start is None:
                raise ValueError(f"line {i + 1}: {END!r} without a {BEGIN!r} before it")
            blocks.append((start, i))
            start = None
        elif BEGIN in line or END in line:
            raise ValueError(f"line {i + 1}: a solution marker must stand alone on its line, got {line.strip()!r}")
    if start is not None:
        raise ValueError(f"line {start + 1}: {BEGIN!r} is never closed by {END!r}")
    return blocks


def strip_solutions(source: str) -> str:
    """A cell's source with every solution block replaced by `STUB`, indented like the block's BEGIN line."""
    lines = source.splitlines()
    out, last = [], 0
    for first, end in solution_blocks(source):
        indent = lines[first][: len(lines[first]) - len(lines[first].lstrip())]
        out += lines[last:first] + [indent + STUB]
        last = end + 1
    return "\n".join(out + lines[last:])


def solution_source(source: str) -> str:
    """A cell's source with the solution marker lines removed: the solution as a reader sees it."""
    solution_blocks(source)  # malformed markers raise
    return "\n".join(line for line in source.splitlines() if line.strip() not in (BEGIN, END))


def is_exercise(cell: nbformat.NotebookNode) -> bool:
    """A code cell with at least one solution block."""
    return cell.cell_type == "code" and bool(solution_blocks(cell.source))


def student_notebook(nb: nbformat.NotebookNode, name: str = "notebook") -> nbformat.NotebookNode:
    """A copy of `nb` with the solutions of its code cells replaced by `STUB` and all outputs cleared."""
    student = copy.deepcopy(nb)
    for i, cell in enumerate(student.cells):
        try:
            if cell.cell_type != "code":
                if solution_blocks(cell.source):
                    raise ValueError("solution markers belong in code cells only")
                continue
            cell.source = strip_solutions(cell.source)
        except ValueError as err:
            raise ValueError(f"{name}, cell {i} ({cell.cell_type}): {err}") from err
        cell.outputs = []
        cell.execution_count = None
    return student


def chapter_id(name: str) -> str:
    """The chapter number of a notebook file name (`05_csac.ipynb` -> "05"), else its stem made id-safe."""
    stem = Path(name).stem
    match = re.match(r"\d+", stem)
    return match.group() if match else re.sub(r"[^A-Za-z0-9_-]", "_", stem)


def grade_id(name: str, k: int) -> str:
    """The nbgrader grade id of exercise `k` (from 1) of the notebook `name`: `exNN_k`."""
    return f"ex{chapter_id(name)}_{k}"


def split_exercise(source: str) -> tuple[str, str]:
    """An exercise cell's source -> (answer, check): the check is everything from the first statement after the last solution block."""
    last = solution_blocks(source)[-1][1]
    after = [stmt.lineno - 1 for stmt in ast.parse(source).body if stmt.lineno - 1 > last]
    if not after:
        raise ValueError("an exercise cell must end with its check call, after the solution")
    lines = source.splitlines()
    return "\n".join(lines[: after[0]]).rstrip(), "\n".join(lines[after[0] :]).strip()


def nbgrader_checksum(cell: nbformat.NotebookNode) -> str:
    """nbgrader's checksum of a cell (`nbgrader.utils.compute_checksum`): md5 of source, type, flags, id, points."""
    meta = cell.metadata["nbgrader"]
    locked = not meta["solution"] and (meta["grade"] or meta["locked"])
    m = hashlib.md5()
    for part in (cell.source, cell.cell_type, str(meta["grade"]), str(meta["solution"]), str(locked), meta["grade_id"]):
        m.update(part.encode("utf-8"))
    if meta["grade"]:
        m.update(str(float(meta["points"])).encode("utf-8"))
    return m.hexdigest()


def _nbgrader(cell: nbformat.NotebookNode, gid: str, solution: bool, points: float | None = None) -> None:
    """Give `cell` nbgrader metadata: an answer cell (`solution`) or a locked check cell worth `points`."""
    meta = {"grade": not solution, "grade_id": gid, "locked": not solution, "schema_version": 3,
            "solution": solution, "task": False}
    if not solution:
        meta["points"] = points
        cell.metadata.update(editable=False, deletable=False)  # read-only in JupyterLab and Notebook too
    cell.metadata["nbgrader"] = meta
    cell.metadata["nbgrader"].update(checksum=nbgrader_checksum(cell), cell_type=cell.cell_type)


def release_notebook(nb: nbformat.NotebookNode, name: str = "notebook", points: float = POINTS) -> nbformat.NotebookNode:
    """The graded-class version of `nb`: `student_notebook`, each exercise split into an answer cell and a locked check cell."""
    import nbformat

    student = student_notebook(nb, name)
    cells, k = [], 0
    for orig, cell in zip(nb.cells, student.cells):
        cells.append(cell)
        if not is_exercise(orig):
            continue
        k += 1
        try:
            answer, check = split_exercise(orig.source)
        except (ValueError, SyntaxError) as err:
            raise ValueError(f"{name}, exercise {k}: {err}") from err
        cell.source = strip_solutions(answer)
        _nbgrader(cell, grade_id(name, k), solution=True)
        check_cell = nbformat.v4.new_code_cell(check)
        check_cell.id = grade_id(name, k) + CHECK_SUFFIX
        _nbgrader(check_cell, check_cell.id, solution=False, points=points)
        cells.append(check_cell)
    student.cells = cells
    return student


def write_student_versions(src: Path, out: Path, graded: bool = False) -> list[Path]:
    """Student versions of the notebook `src` (or of every `*.ipynb` in the folder `src`) under `out`.

    `graded`: the versions for a graded class (`release_notebook`) instead of `student_notebook`'s.
    """
    import nbformat

    src, out = Path(src), Path(out)
    if not src.exists():
        raise FileNotFoundError(f"no such notebook or folder: {src}")
    paths = sorted(src.glob("*.ipynb")) if src.is_dir() else [src]
    if not paths:
        raise FileNotFoundError(f"no notebooks (*.ipynb) in {src}")
    if out.resolve() in {p.parent.resolve() for p in paths}:
        raise ValueError(f"the output folder {out} holds the source notebooks: choose another one")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for path in paths:
        nb = nbformat.read(path, as_version=4)
        student = release_notebook(nb, path.name) if graded else student_notebook(nb, path.name)
        nbformat.write(student, out / path.name)
        count = sum(is_exercise(c) for c in nb.cells)
        print(f"{path.name}: {count} exercise{'s' * (count != 1)}")
        written.append(out / path.name)
    return written


def perturbed(value: Any) -> Any:
    """A wrong copy of an answer: every number + 1 (booleans negated), a set loses a member; same types and containers."""
    if isinstance(value, torch.Tensor):
        return ~value if value.dtype == torch.bool else value + 1
    if isinstance(value, np.ndarray):
        return ~value if value.dtype == np.bool_ else value + 1
    if isinstance(value, (bool, np.bool_)):
        return not value
    if isinstance(value, (int, float, complex, np.number)):
        return value + 1
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return type(value)(*(perturbed(v) for v in value))
    if isinstance(value, (tuple, list)):
        return type(value)(perturbed(v) for v in value)
    if isinstance(value, dict):
        return {k: perturbed(v) for k, v in value.items()}
    if isinstance(value, (set, frozenset)):  # one member too few, or a bogus member in an empty set
        return type(value)(sorted(value, key=str)[1:]) if value else type(value)({"<wrong member>"})
    raise TypeError(f"cannot make a wrong copy of a {type(value).__name__}")


def wrong(answer: Any) -> Any:
    """A deliberately wrong answer: a function returning `perturbed` results, or a perturbed value."""
    if not callable(answer):
        return perturbed(answer)

    @functools.wraps(answer)
    def shifted(*args, **kwargs):
        return perturbed(answer(*args, **kwargs))

    return shifted


def expect_rejected(check: Callable[..., None], *args: Any, **kwargs: Any) -> str:
    """Call a self-check that must fail (e.g. with `wrong(...)` answers): its AssertionError's message."""
    name = getattr(check, "__qualname__", repr(check))
    try:
        check(*args, **kwargs)
    except AssertionError as err:
        message = str(err).strip().splitlines()[0] if str(err).strip() else ""
        if not message:
            raise AssertionError(f"{name} rejected the wrong answer without saying what is wrong") from err
        print(f"{name} rejects a wrong answer: {message}")
        return message
    raise AssertionError(f"{name} accepted a wrong answer")
