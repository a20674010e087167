"""Student versions of the chapters (`dacsac_lite.classroom`) and the exercises' self-checks.

The slow test runs each chapter's student version in a kernel (DACSAC_FAST=1, as CI), cell by cell:
every cell before the first exercise must run, the first exercise must fail with NotImplementedError.
In the same kernel each exercise is then run three ways: the student version (NotImplementedError),
the solution handed to its check with every output shifted by one (the check must raise
AssertionError), and the solution itself (the check must pass).
"""

from __future__ import annotations

import ast
import importlib
import inspect
import re
from pathlib import Path

import nbformat
import numpy as np
import pytest
import torch
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

from dacsac_lite import classroom
from dacsac_lite.grading import check_calls
from dacsac_lite.cli import main

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
CHECK_MODULES = sorted((ROOT / "dacsac_lite" / "checks").glob("ch[0-9][0-9].py"))
CELL_TIMEOUT_S = 600


def _ids(paths: list[Path]) -> list[str]:
    return [p.stem for p in paths]


# ----------------------------------------------------------------------------------------------
# Solution blocks on hand-written cells
# ----------------------------------------------------------------------------------------------


def test_strip_solutions_keeps_indentation_and_everything_else():
    source = (
        "def f(x):\n"
        "    y = 2\n"
        "    ### BEGIN SOLUTION\n"
        "    return x * y\n"
        "    ### END SOLUTION\n"
        "\n"
        "### BEGIN SOLUTION\n"
        "z = f(3)\n"
        "### END SOLUTION\n"
        "check(f)"
    )
    assert classroom.solution_blocks(source) == [(2, 4), (6, 8)]
    assert classroom.strip_solutions(source) == (
        "def f(x):\n"
        "    y = 2\n"
        "    raise NotImplementedError  # YOUR CODE HERE\n"
        "\n"
        "raise NotImplementedError  # YOUR CODE HERE\n"
        "check(f)"
    )
    assert classroom.strip_solutions("x = 1\nprint(x)") == "x = 1\nprint(x)"
    assert classroom.solution_source(source) == (
        "def f(x):\n    y = 2\n    return x * y\n\nz = f(3)\ncheck(f)"
    )


@pytest.mark.parametrize(
    "source, message",
    [
        ("### BEGIN SOLUTION\nx = 1\n", "never closed"),
        ("x = 1\n### END SOLUTION\n", "without"),
        ("### BEGIN SOLUTION\n### BEGIN SOLUTION\n### END SOLUTION\n", "inside the block"),
        ("x = 1  ### BEGIN SOLUTION\n### END SOLUTION\n", "alone on its line"),
    ],
)
def test_bad_markers_raise(source, message):
    with pytest.raises(ValueError, match=message):
        classroom.solution_blocks(source)


def test_markers_in_markdown_are_refused():
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("### BEGIN SOLUTION\n42\n### END SOLUTION")])
    with pytest.raises(ValueError, match="nb.ipynb, cell 0 .*code cells only"):
        classroom.student_notebook(nb, "nb.ipynb")


def test_cli_writes_student_versions(tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    cell = nbformat.v4.new_code_cell("def f():\n    ### BEGIN SOLUTION\n    return 1\n    ### END SOLUTION\nf()")
    cell.outputs = [nbformat.v4.new_output("execute_result", {"text/plain": "1"}, execution_count=1)]
    cell.execution_count = 1
    nbformat.write(nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("# T"), cell]), src / "00_t.ipynb")
    assert main(["classroom", "student", str(src), str(tmp_path / "out")]) == 0
    student = nbformat.read(tmp_path / "out" / "00_t.ipynb", as_version=4)
    assert student.cells[0].source == "# T"
    assert student.cells[1].source == "def f():\n    raise NotImplementedError  # YOUR CODE HERE\nf()"
    assert student.cells[1].outputs == [] and student.cells[1].execution_count is None
    assert "00_t.ipynb: 1 exercise" in capsys.readouterr().out
    with pytest.raises(ValueError, match="holds the source notebooks"):
        classroom.write_student_versions(src, src)
    with pytest.raises(FileNotFoundError, match="no such notebook or folder"):
        classroom.write_student_versions(tmp_path / "missing", tmp_path / "x")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no notebooks"):
        classroom.write_student_versions(tmp_path / "empty", tmp_path / "x")


# ----------------------------------------------------------------------------------------------
# Wrong answers
# ----------------------------------------------------------------------------------------------


def test_perturbed_changes_every_number_and_keeps_types():
    t, a = torch.tensor([1.5, -2.0]), np.array([[3, 4]])
    out = classroom.perturbed({"t": t, "a": a, "pair": (2, 0.5), "flag": True, "mask": torch.tensor([True, False])})
    assert torch.equal(out["t"], torch.tensor([2.5, -1.0]))
    assert out["a"].tolist() == [[4, 5]] and out["a"].dtype == a.dtype
    assert out["pair"] == (3, 1.5) and isinstance(out["pair"], tuple)
    assert out["flag"] is False and out["mask"].tolist() == [False, True]
    assert classroom.perturbed({"b", "a"}) == {"b"} and classroom.perturbed(frozenset()) == frozenset({"<wrong member>"})
    with pytest.raises(TypeError, match="str"):
        classroom.perturbed("text")


def test_expect_rejected():
    def check_double(fn):
        assert fn(2) == 4, f"2 doubled is 4, got {fn(2)}"

    def check_lenient(fn):
        assert fn(2) > 0, "positive"

    def check_silent(fn):
        if fn(2) != 4:
            raise AssertionError  # no message (a bare assert here would get one from pytest's rewriting)

    assert classroom.expect_rejected(check_double, classroom.wrong(lambda x: 2 * x)) == "2 doubled is 4, got 5"
    with pytest.raises(AssertionError, match="accepted a wrong answer"):
        classroom.expect_rejected(check_lenient, classroom.wrong(lambda x: 2 * x))
    with pytest.raises(AssertionError, match="without saying what is wrong"):
        classroom.expect_rejected(check_silent, classroom.wrong(lambda x: 2 * x))


# ----------------------------------------------------------------------------------------------
# The chapters: static structure
# ----------------------------------------------------------------------------------------------


def _check_name(call: ast.Call) -> str:
    """`chNN.check_x` of a check call (the module taken from the attribute, or from the import for a bare name)."""
    f = call.func
    return f"{f.value.id}.{f.attr}" if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) else f.id


def _exercises(nb: nbformat.NotebookNode) -> list[int]:
    return [i for i, c in enumerate(nb.cells) if classroom.is_exercise(c)]


def test_there_are_chapters():
    assert len(NOTEBOOKS) >= 1, "no chapters in notebooks/"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_every_exercise_calls_its_chapters_check(path):
    nb = nbformat.read(path, as_version=4)
    exercises = _exercises(nb)
    assert exercises, f"{path.name} has no exercise cell (### BEGIN SOLUTION ... ### END SOLUTION)"
    chapter = f"ch{path.name[:2]}"
    for i in exercises:
        calls = check_calls(nb.cells[i].source)
        assert calls, f"{path.name}, cell {i}: an exercise cell must end with a call to {chapter}.check_*"
        for call in calls:
            name = _check_name(call)
            assert "." not in name or name.startswith(f"{chapter}."), f"{path.name}, cell {i} calls {name}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_student_version_replaces_only_the_solutions(path):
    nb = nbformat.read(path, as_version=4)
    student = classroom.student_notebook(nb, path.name)
    assert [c.cell_type for c in student.cells] == [c.cell_type for c in nb.cells]
    assert student.metadata == nb.metadata
    block = re.compile(r"^([ \t]*)### BEGIN SOLUTION[ \t]*\n.*?^[ \t]*### END SOLUTION[ \t]*$", re.S | re.M)
    for i, (orig, new) in enumerate(zip(nb.cells, student.cells)):
        expected = block.sub(lambda m: m.group(1) + "raise NotImplementedError  # YOUR CODE HERE", orig.source)
        assert new.source == expected, f"{path.name}, cell {i} changed beyond its solution blocks"
        assert "SOLUTION" not in new.source, f"{path.name}, cell {i} still holds a solution marker"
        if new.cell_type == "code":
            assert new.outputs == [] and new.execution_count is None
        assert new.metadata == orig.metadata


@pytest.mark.parametrize("module_path", CHECK_MODULES, ids=_ids(CHECK_MODULES))
def test_every_check_is_used_by_an_exercise(module_path):
    chapter = module_path.stem
    module = importlib.import_module(f"dacsac_lite.checks.{chapter}")
    checks = {n for n, f in inspect.getmembers(module, inspect.isfunction) if n.startswith("check_")
              and f.__module__ == module.__name__}
    assert checks, f"{module_path.name} defines no check_* function"
    notebooks = [p for p in NOTEBOOKS if p.name.startswith(chapter[2:] + "_")]
    assert len(notebooks) == 1, f"{chapter} needs exactly one chapter notebook {chapter[2:]}_*.ipynb, found {notebooks}"
    nb = nbformat.read(notebooks[0], as_version=4)
    used = {_check_name(c).split(".")[-1] for i in _exercises(nb) for c in check_calls(nb.cells[i].source)}
    assert checks <= used, f"checks never called by an exercise of {notebooks[0].name}: {sorted(checks - used)}"


# ----------------------------------------------------------------------------------------------
# The chapters: student versions and checks, executed
# ----------------------------------------------------------------------------------------------


def rejected_variant(source: str) -> str:
    """An exercise cell whose check calls get the solution's answers shifted by one and must fail.

    `chNN.check_x(my_fn)` becomes `expect_rejected(chNN.check_x, wrong(my_fn))`: every argument
    that names something the cell defines (its function or value) is replaced by a wrong copy.
    """
    tree = ast.parse(source)
    defined = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    defined |= {t.id for n in ast.walk(tree) if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)}
    lines = source.splitlines()
    calls = check_calls(source)
    if not calls:
        raise ValueError("the exercise cell calls no check")
    for call in reversed(calls):
        def arg(node: ast.expr) -> str:
            text = ast.get_source_segment(source, node)
            return f"wrong({text})" if isinstance(node, ast.Name) and node.id in defined else text

        args = [arg(a) for a in call.args] + [f"{k.arg}={arg(k.value)}" for k in call.keywords]
        if not any(a.startswith("wrong(") or "=wrong(" in a for a in args):
            raise ValueError(f"no argument of {ast.get_source_segment(source, call)} is defined by the cell")
        new = f"expect_rejected({ast.get_source_segment(source, call.func)}, {', '.join(args)})"
        lines[call.lineno - 1 : call.end_lineno] = [lines[call.lineno - 1][: call.col_offset] + new]
    return "from dacsac_lite.classroom import expect_rejected, wrong\n" + "\n".join(lines)


def test_rejected_variant():
    source = "def my_f(x):\n    return x\n\n\nch03.check_f(my_f, size=4)\nch03.check_g(\n    my_f,\n)"
    assert rejected_variant(source) == (
        "from dacsac_lite.classroom import expect_rejected, wrong\n"
        "def my_f(x):\n    return x\n\n\n"
        "expect_rejected(ch03.check_f, wrong(my_f), size=4)\n"
        "expect_rejected(ch03.check_g, wrong(my_f))"
    )
    with pytest.raises(ValueError, match="defined by the cell"):
        rejected_variant("ch03.check_f(other)")


def _plan(nb: nbformat.NotebookNode) -> list[tuple[str, str, str]]:
    """(what, source, expected error name or "") of every cell to run, in order (see the module docstring)."""
    student = classroom.student_notebook(nb)
    plan = []
    for i, (orig, stud) in enumerate(zip(nb.cells, student.cells)):
        if orig.cell_type != "code":
            continue
        if classroom.is_exercise(orig):
            plan.append((f"cell {i}, student version", stud.source, "NotImplementedError"))
            plan.append((f"cell {i}, wrong answer", rejected_variant(orig.source), ""))
            plan.append((f"cell {i}, solution", orig.source, ""))
        else:
            plan.append((f"cell {i}", orig.source, ""))
    return plan


@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_student_version_stops_at_first_exercise_and_checks_reject_wrong_answers(path, monkeypatch):
    monkeypatch.setenv("DACSAC_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    plan = _plan(nbformat.read(path, as_version=4))
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(src) for _, src, _ in plan])
    client = NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    with client.setup_kernel():
        for index, (what, _, expected) in enumerate(plan):
            try:
                client.execute_cell(nb.cells[index], index)
                raised = ""
            except CellExecutionError as err:
                raised = err.ename
                if raised != expected:
                    pytest.fail(f"{path.name}, {what}: expected {expected or 'no error'}, got {raised}:\n{err}")
            assert raised == expected, f"{path.name}, {what}: expected {expected}, it ran without error"
