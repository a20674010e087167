"""The `dacsac-lite` command line: one sub-command per job, each defined next to the code it runs.

Every module listed in `COMMANDS` defines `register(subparsers)`, which adds its sub-command(s)
with `set_defaults(func=...)`; `main` parses the arguments and calls that function.

An expected error ends the command with one line, `dacsac-lite: error: ...`, and exit status 2 for a
command line that cannot run as given (argparse's checks, `outputs.UsageError`) or 1 for work that failed
(a missing or malformed file, a diverged run). `--debug` (or `DACSAC_DEBUG=1`) shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys

from dacsac_lite.outputs import UsageError

COMMANDS = [
    "dacsac_lite.data.prepare",  # prepare
    "dacsac_lite.data.synthetic",  # synth
    "dacsac_lite.demo",  # demo
    "dacsac_lite.train.cli",  # train
    "dacsac_lite.eval.cli",  # eval
    "dacsac_lite.classroom_cli",  # classroom
    "dacsac_lite.book",  # book
    "dacsac_lite.infer",  # infer
]


EXPECTED_ERRORS = (ValueError, OSError, RuntimeError, ImportError)  # what bad input or a failed run raises


class OneLineParser(argparse.ArgumentParser):
    """argparse, with its usage errors on one line: `dacsac-lite: error: <sub-command>: ...`, status 2."""

    def error(self, message: str) -> None:
        where = self.prog.removeprefix("dacsac-lite").strip()
        self.exit(2, f"dacsac-lite: error: {where + ': ' if where else ''}{message} (see --help)\n")


def _number(kind: type, test, what: str):
    """An argparse `type=` converting to `kind` and checking `test` (message: must be `what`)."""

    def convert(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        if not (math.isfinite(value) and test(value)):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return value

    convert.__name__ = what  # argparse names the type in its messages
    return convert


positive_int = _number(int, lambda v: v > 0, "a positive integer")
positive_float = _number(float, lambda v: v > 0, "a positive finite number")
non_negative_float = _number(float, lambda v: v >= 0, "a non-negative finite number")
fraction = _number(float, lambda v: 0 <= v <= 1, "a number in [0, 1]")


def error_line(err: BaseException) -> str:
    """The one line the CLI prints for an expected error (a multi-line message joined)."""
    text = " ".join(line.strip() for line in str(err).splitlines() if line.strip())
    return f"dacsac-lite: error: {text or type(err).__name__}"


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every registered sub-command."""
    parser = OneLineParser(prog="dacsac-lite", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error (also DACSAC_DEBUG=1)")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    args = build_parser().parse_args(argv)
    debug = args.debug or os.environ.get("DACSAC_DEBUG", "") not in ("", "0")
    try:
        result = args.func(args)
    except (UsageError, *EXPECTED_ERRORS) as err:
        if debug:
            raise
        print(error_line(err), file=sys.stderr)
        return 2 if isinstance(err, UsageError) else 1
    except KeyboardInterrupt:
        print("dacsac-lite: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
