"""Graded classes: `dacsac-lite classroom release` (nbgrader metadata) and `classroom grade` (hidden checks).

The grading tests run real kernels: chapter 05's exercises (with its hidden checks in `grading/`) for four
students, and a tiny chapter without torch for the timeout, an edited or deleted check cell, a hidden check
failing and a notebook not handed in. In process, every chapter's solutions must pass its visible and hidden
checks with the library guarded, as the grader runs them.
"""

from __future__ import annotations

import ast
import copy
import csv
from pathlib import Path

import nbformat
import pytest
import torch

from dacsac_lite import classroom, csac, grading
from dacsac_lite.cli import main

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))

TINY_SETUP = "def check_one(fn):\n    assert fn() == 1, f'f() must return 1, got {fn()}'\n    print('check_one: passed')"
TINY_EXERCISE = "def f():\n    ### BEGIN SOLUTION\n    return 1\n    ### END SOLUTION\n\n\ncheck_one(f)"
TINY_HIDDEN = (
    "LIBRARY = {'check_one': ['colorsys.rgb_to_hsv']}\n\n\n"
    "def check_one(fn):\n    assert isinstance(fn(), int), f'f() must return an int, got {type(fn()).__name__}'\n"
)


def _meta(cell: nbformat.NotebookNode) -> dict:
    return cell.metadata.get("nbgrader", {})


def _rows(path: Path) -> dict[tuple[str, str], tuple[str, str, str]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == ["student", "notebook", "exercise", "points", "max_points", "message"]
        return {(r["student"], r["exercise"]): (r["points"], r["max_points"], r["message"]) for r in reader}


# ----------------------------------------------------------------------------------------------
# Release
# ----------------------------------------------------------------------------------------------


def test_split_exercise():
    assert classroom.split_exercise(TINY_EXERCISE) == (
        "def f():\n    ### BEGIN SOLUTION\n    return 1\n    ### END SOLUTION", "check_one(f)"
    )
    source = "def g():\n    ### BEGIN SOLUTION\n    return 2\n    ### END SOLUTION\n\nfrom m import ch08\nch08.check_g(g)"
    assert classroom.split_exercise(source)[1] == "from m import ch08\nch08.check_g(g)"
    with pytest.raises(ValueError, match="must end with its check call"):
        classroom.split_exercise("### BEGIN SOLUTION\nx = 1\n### END SOLUTION")
    assert classroom.chapter_id("05_csac.ipynb") == "05" and classroom.chapter_id("my lab.ipynb") == "my_lab"


def test_release_checksums_match_nbgrader():
    """Checksums as nbgrader 0.9.6's `compute_checksum` gives them for these two cells (computed with nbgrader)."""
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(TINY_EXERCISE)])
    answer, check = classroom.release_notebook(nb, "90_tiny.ipynb").cells
    assert answer.source == "def f():\n    raise NotImplementedError  # YOUR CODE HERE"
    assert _meta(answer) == {"grade": False, "grade_id": "ex90_1", "locked": False, "schema_version": 3,
                             "solution": True, "task": False, "checksum": "5a4f0ecd52cd96cd81b5387c6ae139e8",
                             "cell_type": "code"}
    assert check.source == "check_one(f)" and check.id == "ex90_1_check"
    assert _meta(check) == {"grade": True, "grade_id": "ex90_1_check", "locked": True, "points": 1.0,
                            "schema_version": 3, "solution": False, "task": False,
                            "checksum": "2409bc5741f5e0993b43cbf9772b07b2", "cell_type": "code"}
    assert check.metadata["editable"] is False and check.metadata["deletable"] is False


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_release_splits_every_exercise_into_answer_and_locked_check(path):
    nb = nbformat.read(path, as_version=4)
    released = classroom.release_notebook(nb, path.name)
    exercises = [c for c in nb.cells if classroom.is_exercise(c)]
    graded = [c for c in released.cells if _meta(c)]
    assert len(graded) == 2 * len(exercises) == len(released.cells) - len(nb.cells) + len(exercises)
    nbformat.validate(released)
    for k, (orig, answer, check) in enumerate(zip(exercises, graded[::2], graded[1::2]), start=1):
        gid = f"ex{path.name[:2]}_{k}"
        solution, expected_check = classroom.split_exercise(orig.source)
        assert _meta(answer)["grade_id"] == gid and _meta(answer)["solution"] and not _meta(answer)["locked"]
        assert answer.source == classroom.strip_solutions(solution) and "SOLUTION" not in answer.source
        assert _meta(check)["grade_id"] == gid + "_check" and _meta(check)["locked"] and _meta(check)["points"] == 1
        assert check.source == expected_check and check.source.split("(")[0].split(".")[-1].startswith("check_")
    assert all(c.outputs == [] for c in released.cells if c.cell_type == "code")


def test_cli_release(tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    nbformat.write(nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(TINY_EXERCISE)]), src / "90_tiny.ipynb")
    assert main(["classroom", "release", str(src), str(tmp_path / "out")]) == 0
    released = nbformat.read(tmp_path / "out" / "90_tiny.ipynb", as_version=4)
    assert [_meta(c)["grade_id"] for c in released.cells] == ["ex90_1", "ex90_1_check"]
    assert "wrote 1 student notebook" in capsys.readouterr().out


# ----------------------------------------------------------------------------------------------
# Guarded library functions
# ----------------------------------------------------------------------------------------------


def test_guarded_refuses_callers_outside_the_library_and_restores():
    h, q = torch.tensor([[1.0, 2.0, -4.0]]), torch.tensor([[0.5, 2.0, -2.0]])
    with grading.guarded(["dacsac_lite.csac.relative_l1"], []) as refused:
        with pytest.raises(grading.LibraryCall, match="calls dacsac_lite.csac.relative_l1"):
            csac.relative_l1(h, q)  # this test file is not the library
        alias = csac.relative_l1
        with pytest.raises(grading.LibraryCall):
            alias(h, q)  # however the function is held
        boxes = [torch.tensor([[0.0, 0.0, 4.0, 4.0]])]
        result = csac.csac_loss(torch.rand(1, 3, 4, 4) + 0.1, torch.rand(1, 1, 4, 4) + 1.0, boxes, num_hypotheses=None)
        assert torch.isfinite(result.loss)  # the library's own calls go through
    assert refused == ["dacsac_lite.csac.relative_l1"] * 2
    assert torch.allclose(csac.relative_l1(h, q), torch.tensor([1.0]))  # restored


# ----------------------------------------------------------------------------------------------
# Grading in kernels
# ----------------------------------------------------------------------------------------------


def _chapter05(tmp_path: Path) -> tuple[Path, nbformat.NotebookNode, dict[str, str]]:
    """Chapter 05's exercise cells after a setup cell -> (source folder, released notebook, solution per grade id)."""
    nb = nbformat.read(ROOT / "notebooks" / "05_csac.ipynb", as_version=4)
    exercises = [c for c in nb.cells if classroom.is_exercise(c)]
    setup = "import torch\nfrom dacsac_lite import csac\nfrom dacsac_lite.checks import ch05"
    nb.cells = [nbformat.v4.new_code_cell(setup), *exercises]
    src = tmp_path / "src"
    src.mkdir()
    nbformat.write(nb, src / "05_csac.ipynb")
    solutions = {classroom.grade_id("05_csac.ipynb", k): classroom.solution_source(classroom.split_exercise(c.source)[0])
                 for k, c in enumerate(exercises, start=1)}
    return src, classroom.release_notebook(nb, "05_csac.ipynb"), solutions


def _hand_in(folder: Path, name: str, nb: nbformat.NotebookNode, notebook: str, answers: dict[str, str | None]) -> None:
    """Student `name` hands in `nb` as `notebook`, the cells of `answers`' grade ids rewritten (None: deleted)."""
    nb = copy.deepcopy(nb)
    for cell in nb.cells:
        cell.source = answers.get(_meta(cell).get("grade_id"), cell.source)
    nb.cells = [c for c in nb.cells if c.source is not None]
    (folder / name).mkdir(parents=True)
    nbformat.write(nb, folder / name / notebook)


def test_grade_full_untouched_and_library_calling_answers(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DACSAC_FAST", "1")
    src, released, solutions = _chapter05(tmp_path)
    subs = tmp_path / "submissions"
    _hand_in(subs, "full", released, "05_csac.ipynb", solutions)
    _hand_in(subs, "untouched", released, "05_csac.ipynb", {})
    _hand_in(subs, "library", released, "05_csac.ipynb",
             {**solutions, "ex05_1": "my_relative_l1 = lambda h, q, eps: csac.relative_l1(h, q, eps)"})
    _hand_in(subs, "alias", released, "05_csac.ipynb", {**solutions, "ex05_2": "my_penalty = csac.contrastive_penalty"})
    out = tmp_path / "grades.csv"
    assert main(["classroom", "grade", str(subs), "--out", str(out), "--source", str(src), "--timeout", "120"]) == 0
    rows = _rows(out)
    assert len(rows) == 8
    assert rows["full", "05.1"] == ("1", "1", "passed (2 checks)") and rows["full", "05.2"][0] == "1"
    assert rows["untouched", "05.1"][0] == rows["untouched", "05.2"][0] == "0"
    assert "NotImplementedError" in rows["untouched", "05.1"][2]
    assert rows["library", "05.1"][0] == "0" and "calls dacsac_lite.csac.relative_l1" in rows["library", "05.1"][2]
    assert rows["library", "05.2"][0] == "1"
    assert rows["alias", "05.2"][0] == "0" and "is dacsac_lite.csac.contrastive_penalty" in rows["alias", "05.2"][2]
    assert rows["alias", "05.1"][0] == "1"
    feedback = (tmp_path / "feedback" / "library.md").read_text()
    assert "Total: 1 / 2 points" in feedback and "- 05.1 (0 / 1): the answer calls" in feedback
    assert "Total: 2 / 2 points" in (tmp_path / "feedback" / "full.md").read_text()
    assert "full/05_csac.ipynb: 2 / 2 points" in capsys.readouterr().out


def test_grade_timeout_edited_or_deleted_checks_hidden_failure_and_missing(tmp_path):
    src, checks, subs = tmp_path / "src", tmp_path / "checks", tmp_path / "submissions"
    src.mkdir()
    checks.mkdir()
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(TINY_SETUP), nbformat.v4.new_code_cell(TINY_EXERCISE)])
    nbformat.write(nb, src / "90_tiny.ipynb")
    (checks / "ch90.py").write_text(TINY_HIDDEN)
    released = classroom.release_notebook(nb, "90_tiny.ipynb")
    right = "def f():\n    return 1"
    _hand_in(subs, "hangs", released, "90_tiny.ipynb", {"ex90_1": "import time\ntime.sleep(60)\n" + right})
    _hand_in(subs, "edits_check", released, "90_tiny.ipynb", {"ex90_1": "def f():\n    return 2", "ex90_1_check": "pass"})
    _hand_in(subs, "deletes_check", released, "90_tiny.ipynb", {"ex90_1": right, "ex90_1_check": None})
    _hand_in(subs, "float", released, "90_tiny.ipynb", {"ex90_1": "def f():\n    return 1.0"})  # == 1, not an int
    _hand_in(subs, "library", released, "90_tiny.ipynb", {"ex90_1": "import colorsys\ndef f():\n    return round(3 * colorsys.rgb_to_hsv(0, 1, 0)[0])"})
    _hand_in(subs, "other", released, "99_other.ipynb", {})
    out = tmp_path / "grades.csv"
    # the limit sits between a kernel's start and run of the tiny notebook (a few seconds, more on a loaded
    # CI machine: 6 s was once too short there) and the 60 s the hanging answer sleeps
    grades = grading.grade_submissions(subs, out, src, checks, timeout=20)
    assert len(grades) == 6
    rows = _rows(out)
    assert rows["hangs", "90.1"] == ("0", "1", "the notebook ran past its time limit of 20 s")
    assert rows["edits_check", "90.1"] == ("0", "1", "check: f() must return 1, got 2")
    assert rows["deletes_check", "90.1"] == ("1", "1", "passed (2 checks)")
    assert rows["float", "90.1"] == ("0", "1", "hidden check: f() must return an int, got float")
    assert rows["library", "90.1"][0] == "0" and "calls colorsys.rgb_to_hsv" in rows["library", "90.1"][2]
    assert rows["other", "90.1"] == ("0", "1", "not handed in")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_hidden_checks_accept_the_solutions_under_guard(path, monkeypatch):
    """Each chapter's solutions, run as student code with the chapter's imports, pass its visible and hidden checks."""
    monkeypatch.setenv("DACSAC_FAST", "1")
    hidden = ROOT / "grading" / f"ch{path.name[:2]}.py"
    assert hidden.is_file(), f"no hidden checks for {path.name}"
    nb = nbformat.read(path, as_version=4)
    trees = [ast.parse(c.source) for c in nb.cells if c.cell_type == "code" and not classroom.is_exercise(c)]
    imports = [ast.unparse(s) for t in trees for s in t.body if isinstance(s, (ast.Import, ast.ImportFrom))]
    ns: dict = {}
    cell_file = Path("/tmp/dacsac_cell.py")  # not a library file: the solutions run as a student's code would
    exec(compile("\n".join(imports), str(cell_file), "exec"), ns)
    module = grading._hidden_module(hidden)
    for paths in module.LIBRARY.values():
        for dotted in paths:
            grading._resolve(dotted)
    for exercise, cell in zip(grading.exercises(nb, path.name), [c for c in nb.cells if classroom.is_exercise(c)]):
        answer = classroom.solution_source(classroom.split_exercise(cell.source)[0])
        exec(compile(answer, str(cell_file), "exec"), ns)
        assert grading.run_checks(ns, exercise.check, str(hidden)) == {"passed": True, "message": "passed (2 checks)"}
