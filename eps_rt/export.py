"""Where the results of a log go on disk: output folders, and the log's topics as CSV.

Kept apart from the analysis (:mod:`eps_rt.report`) because it is file handling, shared:
:func:`output_folder` creates the report's folder and ``eps-rt replay``'s comparison folder
with one kind of error message; :func:`check_output_folder` refuses a folder before the work,
creating nothing, so that a refused run leaves no empty folder; :func:`export_csv` writes
every topic that was read.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

from eps_rt.errors import ConfigError
from eps_rt.logread import EpsLog


def output_folder(path: str | Path, what: str) -> Path:
    """Create the folder ``path`` (and its parents) for written results; returns it.

    Raises
    ------
    ConfigError
        The folder cannot be created; the message names ``what`` (e.g. "report folder").
    """
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"cannot create {what} {folder}: {error.strerror}") from error
    return folder


def check_output_folder(path: str | Path, what: str) -> None:
    """Refuse a folder :func:`output_folder` could not create, creating nothing.

    For checking the outputs before the work, so that a refused run leaves no empty folder.

    Raises
    ------
    ConfigError
        ``path`` is an existing file, is or lies under a file or a symlink to nothing, or its
        nearest existing folder is not writable; the message names ``what`` and reads as
        :func:`output_folder`'s.
    """
    folder = Path(path)
    existing = folder
    while not os.path.lexists(existing) and existing != existing.parent:
        existing = existing.parent
    if existing.is_symlink() and not existing.exists():   # to nothing: mkdir will not follow it
        raise ConfigError(f"cannot create {what} {folder}: File exists")
    if existing == folder and not folder.is_dir():
        raise ConfigError(f"cannot create {what} {folder}: File exists")
    if not existing.is_dir():
        raise ConfigError(f"cannot create {what} {folder}: Not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"cannot create {what} {folder}: Permission denied")


CSV_BATCH_ROWS = 100_000
"""Rows written between two looks at the clock for a progress line."""


def export_csv(log: EpsLog, directory: str | Path,
               progress: Callable[[str], None] | None = None,
               every_s: float = 5.0) -> list[Path]:
    """Every topic that was read as ``DIR/<topic with / as _>.csv`` with a ``log_time_ns``
    column first; returns the files written.

    ``progress`` gets a line at most every ``every_s`` [s] while rows are written (an hour
    of frames is minutes of CSV), naming the topic and the rows done of its total.
    """
    import csv

    directory = output_folder(directory, "CSV folder")
    out = []
    last = time.monotonic()
    for topic, table in log.tables.items():
        path = directory / (topic.strip("/").replace("/", "_") + ".csv")
        columns = [table.log_time_ns.tolist()] + [
            [repr(v) if isinstance(v, float) else v for v in table[f].tolist()]
            for f in table.fields]
        rows = len(columns[0])
        with open(path, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["log_time_ns", *table.fields])
            for start in range(0, rows, CSV_BATCH_ROWS):
                stop = min(start + CSV_BATCH_ROWS, rows)
                writer.writerows(zip(*(c[start:stop] for c in columns), strict=True))
                if progress is not None and time.monotonic() - last >= every_s:
                    progress(f"CSV {topic}: {stop} of {rows} rows")
                    last = time.monotonic()
        out.append(path)
    return out
