"""`dacsac-lite classroom grade SUBMISSIONS --out grades.csv`: every student's notebooks run headless and scored.

SUBMISSIONS holds one folder per student with the notebooks they hand in (the versions `dacsac-lite
classroom release` wrote, with their answers). Each notebook is matched by file name to its chapter in
`--source` (the instructor's notebooks, solutions included) and run in a fresh kernel (nbclient, working
directory `--source`, a time limit for the whole notebook). Each exercise's locked check cell is replaced
by the grader's own cell, so an edited or deleted check changes nothing; that cell runs, in the student's
kernel:

1. the chapter's visible check (`dacsac_lite.checks.chNN`, as in the student's copy), then
2. the hidden checks of `--checks DIR/chNN.py` (same names `check_*`, other inputs, never in the student's
   copy nor in the package), while the library's own functions for that exercise (the module's `LIBRARY`:
   check name -> dotted paths) are guarded: called from anywhere but the library or the checks (the student's
   code, however it holds the function), a guarded function raises `LibraryCall` and the exercise scores 0;
   a guarded function handed to a check as the answer itself (also through `functools.partial`) scores 0 too.

An exercise scores its points when every check passes and no guarded function was called, else 0. The CSV
has one row per student and exercise (`student, notebook, exercise, points, max_points, message`) for every
chapter anyone handed in; `--feedback DIR` (default: `feedback/` next to the CSV) gets `<student>.md`.
"""

from __future__ import annotations

import ast
import contextlib
import csv
import functools
import importlib
import importlib.util
import json
import sys
import sysconfig
import time
import types
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

from dacsac_lite import classroom

if TYPE_CHECKING:  # nbformat and nbclient come with the notebook and test extras; imported where used
    import nbformat

ROOT = Path(__file__).resolve().parents[1]
SOURCE_DIR = ROOT / "notebooks"
CHECKS_DIR = ROOT / "grading"
MARKER = "@@dacsac-grade@@ "  # starts the result line the grader cell prints
COLUMNS = ["student", "notebook", "exercise", "points", "max_points", "message"]
_PACKAGE_DIR = Path(__file__).resolve().parent
_THIRD_PARTY = tuple(str(Path(sysconfig.get_paths()[k]).resolve()) for k in ("stdlib", "platstdlib", "purelib", "platlib"))


class LibraryCall(AssertionError):
    """A guarded library function was called by the student's code."""


def _refusal(path: str, how: str = "calls") -> str:
    """The message of an answer that calls (or is) the library function at `path`."""
    return f"the answer {how} {path}, the library's own answer to this exercise: write it yourself"


@dataclass(frozen=True)
class Exercise:
    """One graded exercise of a chapter: where it is, its check cell's source and its points."""

    notebook: str
    label: str
    grade_id: str
    check: str
    points: float


@dataclass(frozen=True)
class Grade:
    """The score of one student on one exercise."""

    student: str
    exercise: Exercise
    points: float
    message: str


# ----------------------------------------------------------------------------------------------
# In the student's kernel: guarded library functions and the checks
# ----------------------------------------------------------------------------------------------


def _resolve(path: str) -> types.FunctionType:
    """The Python function a dotted path names (`pkg.module.function` or `pkg.module.Class.method`)."""
    parts = path.split(".")
    for i in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for name in parts[i:]:
            obj = getattr(obj, name)
        break
    else:
        raise ValueError(f"{path}: no such module")
    fn = getattr(obj, "__func__", obj)
    if not isinstance(fn, types.FunctionType):
        raise ValueError(f"{path} is a {type(fn).__name__}, not a Python function: it cannot be guarded")
    return fn


def _from_library(frame: types.FrameType | None, trusted: tuple[str, ...]) -> bool:
    """Whether a call is not the student's: the nearest caller outside third-party code is in `trusted` (or none is)."""
    while frame is not None:
        name = frame.f_code.co_filename
        path = name if name.startswith("<") else str(Path(name).resolve())
        if path.startswith(trusted):
            return True
        if not path.startswith((*_THIRD_PARTY, "<frozen ")):
            return False  # the student's code: a notebook cell, exec'd text, their own module
        frame = frame.f_back
    return True  # only third-party frames: e.g. a thread of the kernel's machinery


def _guard_code(fn: types.FunctionType, key: str) -> types.CodeType:
    """A code object for `fn` that hands every call to the global `key`, with as many free variables as `fn`."""
    free = fn.__code__.co_freevars
    source = "def outer():\n" + "".join(f"    {v} = None\n" for v in free)
    source += "    def guard(*args, **kwargs):\n" + (f"        {', '.join(free)}\n" if free else "")
    source += f"        return {key}(*args, **kwargs)\n    return guard\n"
    scope: dict[str, Any] = {}
    exec(source, scope)
    return scope["outer"]().__code__


@contextlib.contextmanager
def guarded(paths: list[str], trusted: list[Path]) -> Iterator[list[str]]:
    """While inside, the functions at `paths` run only for callers in the library or `trusted`; the list collects refused calls."""
    calls: list[str] = []
    saved: list[tuple[types.FunctionType, types.CodeType, str]] = []
    folders = tuple(str(Path(p).resolve()) for p in [_PACKAGE_DIR, *trusted])
    try:
        for path in dict.fromkeys(paths):
            fn = _resolve(path)
            original = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
            original.__kwdefaults__ = fn.__kwdefaults__

            def handler(*args, _original=original, _path=path, **kwargs):
                if _from_library(sys._getframe(2), folders):
                    return _original(*args, **kwargs)
                calls.append(_path)
                raise LibraryCall(_refusal(_path))

            key = f"__dacsac_guard_{len(saved)}__"
            fn.__globals__[key] = handler
            saved.append((fn, fn.__code__, key))
            fn.__code__ = _guard_code(fn, key)
        yield calls
    finally:
        for fn, code, key in reversed(saved):
            fn.__code__ = code
            fn.__globals__.pop(key, None)


def check_calls(source: str) -> list[ast.Call]:
    """Top-level calls `chNN.check_x(...)` or `check_x(...)` of a check cell."""
    calls = []
    for stmt in ast.parse(source).body:
        if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Call):
            f = stmt.value.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if name.startswith("check_"):
                calls.append(stmt.value)
    return calls


def _call_name(call: ast.Call) -> str:
    """`check_x` of a check call."""
    return call.func.attr if isinstance(call.func, ast.Attribute) else call.func.id


def _handed_library(ns: dict, calls: list[ast.Call], paths: list[str]) -> str | None:
    """The path of a guarded function that a check call gets as an argument (a name of `ns`), or None."""
    targets = [(_resolve(p), p) for p in paths]
    for call in calls:
        for node in [*call.args, *(k.value for k in call.keywords)]:
            value = ns.get(node.id) if isinstance(node, ast.Name) else None
            while isinstance(value, functools.partial):
                value = value.func
            value = getattr(value, "__func__", value)
            for fn, path in targets:
                if value is fn or getattr(value, "__code__", None) is fn.__code__:
                    return path
    return None


def _failure(err: BaseException, where: str) -> str:
    """One line saying why a check failed."""
    text = str(err).strip().splitlines()[0] if str(err).strip() else ""
    if isinstance(err, LibraryCall):
        return text
    if isinstance(err, NotImplementedError):
        return "not answered: the answer still raises NotImplementedError"
    kind = "" if type(err) is AssertionError else f"{type(err).__name__}: "
    return f"{where}: {kind}{text}".rstrip(": ")


def _hidden_module(path: Path) -> types.ModuleType:
    """The hidden checks at `path`, imported under a private name."""
    spec = importlib.util.spec_from_file_location(f"_dacsac_hidden_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_checks(ns: dict, check: str, hidden_path: str | None) -> dict:
    """Grade one exercise in the kernel namespace `ns`: the visible check cell, then the hidden checks, guarded.

    Prints the result after `MARKER` as JSON ({"passed": bool, "message": str}) and returns it.
    """
    calls = check_calls(check)
    names = [_call_name(c) for c in calls]
    result = {"passed": False, "message": ""}
    try:
        hidden = _hidden_module(Path(hidden_path)) if hidden_path else None
        library = getattr(hidden, "LIBRARY", {})
        paths = [p for n in names for p in library.get(n, ())]
        runs = [(check, "check")]
        for call in calls:
            if hasattr(hidden, _call_name(call)):
                args = ast.get_source_segment(check, call)[len(ast.get_source_segment(check, call.func)):]
                runs.append((f"__dacsac_hidden__.{_call_name(call)}{args}", "hidden check"))
        handed = _handed_library(ns, calls, paths)
        if handed:
            raise LibraryCall(_refusal(handed, "is"))
        with guarded(paths, [Path(hidden_path).parent] if hidden_path else []) as refused:
            ns["__dacsac_hidden__"] = hidden
            try:
                for source, where in runs:
                    try:
                        exec(compile(source, f"<{where}>", "exec"), ns)
                    except Exception as err:  # the student's code may raise anything: it is the message
                        result["message"] = _failure(err, where)
                        break
            finally:
                ns.pop("__dacsac_hidden__", None)
        if refused:
            result["message"] = _refusal(refused[0])
        elif not result["message"]:
            result = {"passed": True, "message": f"passed ({len(runs)} check{'s' * (len(runs) != 1)})"}
    except Exception as err:  # a failure before the checks ran (a LibraryCall for a handed-in function)
        result["message"] = _failure(err, "grader")
    print(MARKER + json.dumps(result), flush=True)
    return result


# ----------------------------------------------------------------------------------------------
# On the instructor's side: the exercises, the graded notebook, the run
# ----------------------------------------------------------------------------------------------


def exercises(nb: nbformat.NotebookNode, name: str, points: float = 1.0) -> list[Exercise]:
    """The exercises of an instructor's notebook `name`, numbered `NN.k` in order."""
    chapter = classroom.chapter_id(name)
    cells = [c for c in nb.cells if classroom.is_exercise(c)]
    return [
        Exercise(name, f"{chapter}.{k}", classroom.grade_id(name, k), classroom.split_exercise(c.source)[1], points)
        for k, c in enumerate(cells, start=1)
    ]


def grader_cell(exercise: Exercise, hidden: Path | None) -> nbformat.NotebookNode:
    """The cell that grades `exercise` in the student's kernel (it takes the place of the locked check cell)."""
    import nbformat

    source = (
        "from dacsac_lite.grading import run_checks as __dacsac_run_checks__\n"
        f"__dacsac_run_checks__(globals(), {exercise.check!r}, {str(hidden) if hidden else None!r})\n"
        "del __dacsac_run_checks__"
    )
    cell = nbformat.v4.new_code_cell(source)
    cell.metadata["dacsac_grader"] = exercise.grade_id
    return cell


def _grade_id(cell: nbformat.NotebookNode) -> str:
    """A cell's nbgrader grade id, "" if it has none."""
    return cell.metadata.get("nbgrader", {}).get("grade_id", "")


def graded_notebook(
    submission: nbformat.NotebookNode, items: list[Exercise], hidden: Path | None
) -> tuple[nbformat.NotebookNode, dict[str, str]]:
    """`submission`, changed in place: a grader cell in place of each check cell (or after its answer) -> (notebook, missing answers).

    Exercises are found by grade id: answer cell `exNN_k`, check cell `exNN_k_check` (as `release` writes them).
    """
    by_id = {e.grade_id: e for e in items}
    ids = {_grade_id(c) for c in submission.cells}
    missing = {g: f"the answer cell {g} is missing from the notebook" for g in by_id if g not in ids}
    cells = []
    for cell in submission.cells:
        gid = _grade_id(cell)
        owner = gid.removesuffix(classroom.CHECK_SUFFIX)
        if gid.endswith(classroom.CHECK_SUFFIX) and owner in by_id:
            if owner not in missing:
                cells.append(grader_cell(by_id[owner], hidden))
            continue
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
        cells.append(cell)
        if gid in by_id and gid + classroom.CHECK_SUFFIX not in ids:  # its check cell was deleted
            cells.append(grader_cell(by_id[gid], hidden))
    submission.cells = cells
    return submission, missing


def _result(cell: nbformat.NotebookNode) -> dict | None:
    """The result a grader cell printed, or a failure read from its error output, or None if it never ran."""
    for out in reversed(cell.get("outputs", [])):
        if out.output_type == "stream":
            lines = [line for line in out.text.splitlines() if line.startswith(MARKER)]
            if lines:
                return json.loads(lines[-1][len(MARKER):])
        if out.output_type == "error":
            return {"passed": False, "message": f"grader: {out.ename}: {out.evalue}"}
    return None


def run_notebook(nb: nbformat.NotebookNode, cwd: Path, timeout: float) -> str:
    """Execute `nb` in place in a fresh kernel, errors allowed, within `timeout` seconds -> "" or why it stopped."""
    from nbclient import NotebookClient
    from nbclient.exceptions import CellTimeoutError, DeadKernelError

    client = NotebookClient(nb, timeout=int(timeout), kernel_name="python3", allow_errors=True,
                            shutdown_kernel="immediate", resources={"metadata": {"path": str(cwd)}})
    deadline = time.monotonic() + timeout
    with client.setup_kernel():
        for index, cell in enumerate(nb.cells):
            if cell.cell_type != "code":
                continue
            client.timeout = max(1, int(deadline - time.monotonic()))
            try:
                client.execute_cell(cell, index)
            except CellTimeoutError:
                return f"the notebook ran past its time limit of {timeout:g} s"
            except DeadKernelError:
                return "the kernel died"
    return ""


def grade_notebook(student: str, path: Path | None, items: list[Exercise], cwd: Path, hidden: Path | None,
                   timeout: float) -> list[Grade]:
    """Run one student's notebook (None: not handed in) and score each of its exercises."""
    import nbformat

    if path is None:
        return [Grade(student, e, 0.0, "not handed in") for e in items]
    try:
        submission = nbformat.read(path, as_version=4)
    except Exception as err:  # a broken file scores 0, it does not stop the class's grading
        return [Grade(student, e, 0.0, f"unreadable notebook: {err}".splitlines()[0]) for e in items]
    nb, missing = graded_notebook(submission, items, hidden)
    stopped = run_notebook(nb, cwd, timeout) if len(missing) < len(items) else ""
    results = {c.metadata["dacsac_grader"]: _result(c) for c in nb.cells if "dacsac_grader" in c.metadata}
    grades = []
    for e in items:
        result = results.get(e.grade_id)
        if e.grade_id in missing:
            grades.append(Grade(student, e, 0.0, missing[e.grade_id]))
        elif result is None:
            grades.append(Grade(student, e, 0.0, stopped or "the check never ran"))
        else:
            grades.append(Grade(student, e, e.points if result["passed"] else 0.0, result["message"]))
    return grades


def write_feedback(path: Path, student: str, grades: list[Grade]) -> None:
    """A student's feedback file (Markdown): points per notebook and exercise, with what failed."""
    total, best = sum(g.points for g in grades), sum(g.exercise.points for g in grades)
    lines = [f"# Feedback for {student}", "", f"Total: {total:g} / {best:g} points"]
    for notebook in dict.fromkeys(g.exercise.notebook for g in grades):
        mine = [g for g in grades if g.exercise.notebook == notebook]
        lines += ["", f"## {notebook}: {sum(g.points for g in mine):g} / {sum(g.exercise.points for g in mine):g}", ""]
        lines += [f"- {g.exercise.label} ({g.points:g} / {g.exercise.points:g}): {g.message}" for g in mine]
    path.write_text("\n".join(lines) + "\n")


def grade_submissions(submissions: Path, out: Path, source: Path = SOURCE_DIR, checks: Path = CHECKS_DIR,
                      feedback: Path | None = None, timeout: float = 900.0) -> list[Grade]:
    """Grade every student folder of `submissions`: the CSV at `out`, a feedback file per student."""
    import nbformat

    submissions, source, checks = Path(submissions), Path(source), Path(checks)
    for what, folder in (("submissions", submissions), ("source notebooks", source), ("hidden checks", checks)):
        if not folder.is_dir():
            raise FileNotFoundError(f"no {what} folder {folder}")
    students = sorted(p for p in submissions.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not students:
        raise FileNotFoundError(f"no student folders in {submissions}")
    handed = {s.name: {p.name: p for p in s.glob("*.ipynb")} for s in students}
    names = sorted({n for files in handed.values() for n in files if (source / n).is_file()})
    for n in sorted({n for files in handed.values() for n in files} - set(names)):
        print(f"warning: {n} is not a notebook of {source}: not graded")
    if not names:
        raise FileNotFoundError(f"no handed-in notebook matches a notebook of {source}")
    plan = {}
    for n in names:
        hidden = checks / f"ch{classroom.chapter_id(n)}.py"
        if not hidden.is_file():
            print(f"warning: no hidden checks {hidden} for {n}: only its visible checks run")
        plan[n] = (exercises(nbformat.read(source / n, as_version=4), n), hidden if hidden.is_file() else None)
    feedback = Path(feedback) if feedback else Path(out).parent / "feedback"
    feedback.mkdir(parents=True, exist_ok=True)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    grades = []
    for student in students:
        mine = []
        for n in names:
            start = time.monotonic()
            items, hidden = plan[n]
            mine += grade_notebook(student.name, handed[student.name].get(n), items, source, hidden, timeout)
            got = sum(g.points for g in mine if g.exercise.notebook == n)
            print(f"{student.name}/{n}: {got:g} / {sum(e.points for e in items):g} points ({time.monotonic() - start:.0f} s)")
        write_feedback(feedback / f"{student.name}.md", student.name, mine)
        grades += mine
    with open(out, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for g in grades:
            writer.writerow([g.student, g.exercise.notebook, g.exercise.label, f"{g.points:g}", f"{g.exercise.points:g}",
                             g.message])
    return grades
