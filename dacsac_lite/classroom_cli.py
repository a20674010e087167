"""`dacsac-lite classroom student|release|grade`: the command line of `classroom` (student versions) and `grading`."""

from __future__ import annotations

import argparse
from pathlib import Path

from dacsac_lite import classroom, grading


def _student_command(args: argparse.Namespace) -> int:
    written = classroom.write_student_versions(args.src, args.out, graded=args.classroom_command == "release")
    print(f"wrote {len(written)} student notebook{'s' * (len(written) != 1)} to {args.out}")
    return 0


def _grade_command(args: argparse.Namespace) -> int:
    grades = grading.grade_submissions(args.submissions, args.out, args.source, args.checks, args.feedback, args.timeout)
    print(f"wrote {len(grades)} grades to {args.out}")
    return 0


def register(subparsers) -> None:
    """Add `dacsac-lite classroom student SRC OUT`, `classroom release SRC OUT` and `classroom grade SUBMISSIONS`."""
    parser = subparsers.add_parser("classroom", help="classroom tools: student versions of the chapters, grading",
                                   description=classroom.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="classroom_command", required=True)
    p = sub.add_parser("student", help="write student notebooks: solutions replaced by raise NotImplementedError")
    p.add_argument("src", type=Path, help="a notebook or a folder of notebooks (e.g. notebooks/)")
    p.add_argument("out", type=Path, help="output folder for the student versions")
    p.set_defaults(func=_student_command)
    p = sub.add_parser("release", help="write student notebooks for a graded class (nbgrader metadata, locked checks)")
    p.add_argument("src", type=Path, help="a notebook or a folder of notebooks (e.g. notebooks/)")
    p.add_argument("out", type=Path, help="output folder for the student versions")
    p.set_defaults(func=_student_command)
    p = sub.add_parser("grade", help="run the students' notebooks with the hidden checks: a CSV of points",
                       description=grading.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("submissions", type=Path, help="a folder with one folder of notebooks per student")
    p.add_argument("--out", type=Path, required=True, help="the CSV to write (student, notebook, exercise, points, ...)")
    p.add_argument("--source", type=Path, default=grading.SOURCE_DIR, help="the instructor's notebooks (with solutions)")
    p.add_argument("--checks", type=Path, default=grading.CHECKS_DIR, help="folder of the hidden checks chNN.py")
    p.add_argument("--feedback", type=Path, default=None, help="folder for <student>.md (default: feedback/ next to --out)")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds one notebook may run")
    p.set_defaults(func=_grade_command)
