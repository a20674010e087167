"""Outputs that never clobber what a user already has, and the command line's error for bad usage.

A command writing a folder either refuses a non-empty one (`check_empty`) or builds its output in a fresh
sibling folder and moves it into place only once it is complete (`staged_folder`): a failed run leaves the
final folder as it was. `--overwrite` is the explicit way to replace what is there.
"""

from __future__ import annotations

import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class UsageError(ValueError):
    """A command line that cannot run as given (the CLI prints one line and exits with status 2)."""


def is_empty(path: Path) -> bool:
    """True where `path` does not exist or is an empty folder."""
    path = Path(path)
    return not path.exists() or (path.is_dir() and not any(path.iterdir()))


def check_empty(path: Path, what: str, overwrite: bool) -> None:
    """Raise UsageError unless `path` is absent or an empty folder, or `overwrite` says to replace it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{what} {path} is a file, not a folder")
    if not overwrite and not is_empty(path):
        raise UsageError(f"{what} {path} exists and is not empty; choose a new folder or pass --overwrite to replace it")


def check_new_file(path: Path, source: Path | None, overwrite: bool) -> None:
    """Raise UsageError where `path` is the input `source` itself, or exists without `overwrite`."""
    path = Path(path)
    if source is not None and path.exists() and path.resolve() == Path(source).resolve():
        raise UsageError(f"output {path} is the input file itself; write to another file")
    if path.exists() and not overwrite:
        raise UsageError(f"output {path} exists; choose a new file or pass --overwrite to replace it")
    if path.is_dir():
        raise UsageError(f"output {path} is a folder, not a file")


def check_not_inside(out: Path, inputs: list[Path | None]) -> None:
    """Raise UsageError where an input path is `out` or lies inside it (replacing `out` would delete it)."""
    out = Path(out).resolve()
    for path in inputs:
        if path is not None and Path(path).resolve().is_relative_to(out):
            raise UsageError(f"input {path} lies inside the output folder {out}; write the output elsewhere")


@contextmanager
def staged_folder(out: Path, overwrite: bool = False, inputs: list[Path | None] = ()) -> Iterator[Path]:
    """Yield a fresh sibling folder of `out`; on success it replaces `out`, on an error it is removed.

    `out` must be absent or empty unless `overwrite` (`check_empty`); with it the old `out` is removed only
    after the new one is complete. No input path may lie inside `out` (`check_not_inside`).
    """
    out = Path(out)
    check_empty(out, "output folder", overwrite)
    check_not_inside(out, list(inputs))
    out.parent.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex[:8]
    staging = out.with_name(f".{out.name}.partial-{tag}")
    staging.mkdir()
    try:
        yield staging
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    old = out.with_name(f".{out.name}.old-{tag}")
    if out.exists():
        out.rename(old)
    staging.rename(out)
    shutil.rmtree(old, ignore_errors=True)
