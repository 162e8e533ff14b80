"""Checks of the paths a command reads and writes, made before any work is done.

A run that simulates for minutes and then fails to write its results has lost those minutes: every
command checks its outputs first with :func:`output_dir` and :func:`output_file`, and its inputs with
:func:`input_file`. Each raises ``ValueError`` with one line naming the option and the path, which the
``softsim`` CLI prints as ``softsim CMD: error: ...`` with exit code 2.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def output_dir(path, *, what: str = "output directory") -> Path:
    """Create ``path`` as a directory if it is missing and check that files can be written in it.

    Args:
        path: the directory.
        what: how the path is named in the error, e.g. ``"--out"``.

    Returns:
        ``path`` as a :class:`pathlib.Path`.

    Raises:
        ValueError: if ``path`` is an existing file, lies below a file, cannot be created or is not
            writable.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {path} is an existing file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{what} {path} cannot be created: {_reason(err)}") from None
    _probe(path, what, path)
    return path


def output_file(path, *, what: str = "output file", overwrite: bool = True) -> Path:
    """Check that the file ``path`` can be written: its directory is made if missing and writable.

    Nothing is written at ``path`` itself (a probe file beside it is made and removed).

    Args:
        path: the file.
        what: how the path is named in the error, e.g. ``"--out"``.
        overwrite: whether an existing file may be replaced.

    Returns:
        ``path`` as a :class:`pathlib.Path`.

    Raises:
        ValueError: if ``path`` is a directory, exists while ``overwrite`` is false, or its directory
            cannot be created or written.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {path} is a directory, not a file")
    if path.exists() and not overwrite:
        raise ValueError(f"{what} {path} exists already; remove it or choose another path")
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise ValueError(f"{what} {path}: {parent} is a file, not a directory")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{what} {path}: its directory cannot be created: {_reason(err)}") from None
    _probe(parent, what, path)
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{what} {path} exists and is not writable")
    return path


def input_file(path, *, what: str = "input file") -> Path:
    """Check that ``path`` is an existing, readable file.

    Raises:
        ValueError: if it is missing, a directory or unreadable.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{what} {path} does not exist")
    if path.is_dir():
        raise ValueError(f"{what} {path} is a directory, not a file")
    if not os.access(path, os.R_OK):
        raise ValueError(f"{what} {path} is not readable")
    return path


def _probe(directory: Path, what: str, path: Path) -> None:
    try:
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".softsim-probe-"):
            pass
    except OSError as err:
        raise ValueError(f"{what} {path} is not writable: {_reason(err)}") from None


def _reason(err: OSError) -> str:
    return err.strerror or str(err)
