# SPDX-License-Identifier: MIT
"""Bundled driving cycles and the reader for users' CSV files.

User CSV format
---------------
Comma-separated, UTF-8 (a byte-order mark is accepted), LF or CRLF line ends.
Blank lines and lines whose first field starts with ``#`` are skipped anywhere.
The first other line is the header; it must name one time column and one speed
column (case and spaces ignored; other columns are ignored):

* time, in seconds: ``time_s``, ``t_s``, ``time``, ``time[s]``, ``t[s]``
  (and ``cycSecs``, as in FASTSim files);
* speed, with its unit in the name:

  - m/s: ``speed_mps``, ``speed_m/s``, ``speed[m/s]``, ``v_mps`` (and ``cycMps``),
  - km/h: ``speed_kmh``, ``speed_km/h``, ``speed[km/h]``, ``v_kmh``.

A speed column without a unit (``speed``, ``v``) is refused rather than guessed.
A road-grade column (``grade``, ``cycGrade``, ``slope``...) must be all zero:
the formulation is flat-road (no grade force), and a cycle with a grade would
be solved as if flat, a plausible but wrong fuel figure; so a non-zero grade is
refused, naming the line, rather than ignored with a warning a script would miss.
Error messages give the file and the **line number** in the file (1-based,
counting header, comments and blank lines), followed by the 1-based **data
row** (counting samples only) where a sample is at fault.
"""

from __future__ import annotations

import csv
import functools
import os
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from hevopt.cycles import nedc
from hevopt.cycles.cycle import KMH_PER_MPS, Cycle, CycleError, from_arrays, validate_samples

TIME_COLUMNS = ("time_s", "t_s", "time", "time[s]", "t[s]", "cycsecs")
SPEED_MPS_COLUMNS = ("speed_mps", "speed_m/s", "speed[m/s]", "v_mps", "cycmps")
SPEED_KMH_COLUMNS = ("speed_kmh", "speed_km/h", "speed[km/h]", "v_kmh")
_UNITLESS_SPEED = ("speed", "v", "velocity", "vehicle_speed")
GRADE_COLUMNS = ("grade", "cycgrade", "road_grade", "slope", "grade_percent", "grade[%]")
"""Road-grade columns: refused when not all zero (the formulation is flat-road)."""


def _bundled_csv(file_name: str) -> Callable[[], tuple[np.ndarray, np.ndarray]]:
    def read() -> tuple[np.ndarray, np.ndarray]:
        resource = resources.files("hevopt.cycles") / "data" / file_name
        with resources.as_file(resource) as path:
            cycle = read_csv(path)
        return cycle.time_s, cycle.speed_mps

    return read


# name -> (reader of 1 Hz arrays, provenance). See data/PROVENANCE.md.
_BUNDLED: dict[str, tuple[Callable[[], tuple[np.ndarray, np.ndarray]], str]] = {
    "udds": (
        _bundled_csv("udds.csv"),
        "US EPA UDDS (FTP-72), fastsim==2.1.5 resources/cycles/udds.csv",
    ),
    "hwfet": (
        _bundled_csv("hwfet.csv"),
        "US EPA HWFET, fastsim==2.1.5 resources/cycles/hwfet.csv",
    ),
    "nedc": (nedc.nedc_arrays, nedc.SOURCE),
    "wltc": (
        _bundled_csv("wltc_3b.csv"),
        "UN GTR No. 15 WLTC class 3b, fastsim==2.1.5 resources/cycles/wltc_3b.csv",
    ),
}

#: Other accepted names (lower case) of the bundled cycles.
ALIASES: dict[str, str] = {
    "ftp72": "udds",
    "ftp-72": "udds",
    "la4": "udds",
    "hfet": "hwfet",
    "wltc3b": "wltc",
    "wltc_3b": "wltc",
    "wltc-3b": "wltc",
}


def available() -> list[str]:
    """Names of the bundled cycles.

    Returns
    -------
    list of str
        ``["udds", "hwfet", "nedc", "wltc"]`` (WLTC is class 3b).
    """
    return list(_BUNDLED)


def _canonical(name: str) -> str | None:
    key = name.strip().lower()
    key = ALIASES.get(key, key)
    return key if key in _BUNDLED else None


@functools.cache
def _bundled(key: str) -> Cycle:
    reader, source = _BUNDLED[key]
    time_s, speed_mps = reader()
    return Cycle(key, time_s, speed_mps, source)


def load(
    name_or_path: str | os.PathLike,
    dt_s: float | None = None,
    *,
    end: Literal["error", "truncate"] = "error",
) -> Cycle:
    """Load a bundled cycle by name, or a user's CSV file.

    Parameters
    ----------
    name_or_path : str or path-like
        A bundled name (case-insensitive): ``"udds"`` (aliases ``"ftp72"``,
        ``"ftp-72"``, ``"la4"``), ``"hwfet"`` (``"hfet"``), ``"nedc"``, ``"wltc"``
        (class 3b; ``"wltc3b"``, ``"wltc_3b"``, ``"wltc-3b"``). Anything else is
        a path to a CSV file in the format of this module's docstring.
    dt_s : float, optional
        Resample onto this uniform step (linear interpolation from t_0). Without
        it the cycle keeps its own step, and a non-uniform file is an error.
    end : {"error", "truncate"}
        With ``dt_s``: what to do when it does not divide the duration (see
        :meth:`Cycle.resample`).

    Returns
    -------
    Cycle
        Bundled cycles are named by their canonical name and sampled at 1 Hz
        unless ``dt_s`` is given.

    Raises
    ------
    CycleError
        Unknown name (the message lists the bundled ones), or any problem with
        the file (see :func:`read_csv`).
    """
    if isinstance(name_or_path, str):
        key = _canonical(name_or_path)
        if key is not None:
            cycle = _bundled(key)
            if dt_s is None or abs(float(dt_s) - cycle.dt_s) <= 1e-12 * cycle.dt_s:
                return cycle
            return cycle.resample(dt_s, end=end)
        path = Path(name_or_path)
        if not path.exists() and not path.suffix and len(path.parts) == 1:
            names = ", ".join(available())
            aliases = ", ".join(f"{a} -> {k}" for a, k in ALIASES.items())
            raise CycleError(
                f"unknown cycle {name_or_path!r}: bundled cycles are {names} "
                f"(aliases: {aliases}); anything else must be a path to a CSV file"
            )
    return read_csv(name_or_path, dt_s=dt_s, end=end)


def _normalise(column: str) -> str:
    return "".join(column.split()).lower()


def read_csv(
    path: str | os.PathLike,
    *,
    name: str | None = None,
    dt_s: float | None = None,
    end: Literal["error", "truncate"] = "error",
) -> Cycle:
    """Read a cycle from a CSV file (format in the module docstring).

    Parameters
    ----------
    path : str or path-like
        The file.
    name : str, optional
        Cycle name; default the file's stem.
    dt_s : float, optional
        Resample onto this uniform step; required if the file's step is not
        uniform.
    end : {"error", "truncate"}
        With ``dt_s``: see :meth:`Cycle.resample`.

    Returns
    -------
    Cycle
        ``source`` is the resolved path of the file.

    Raises
    ------
    CycleError
        Missing or empty file, no header or unusable columns, a field that is
        not a number, NaN or infinite values, negative speed, time not strictly
        increasing, non-uniform step without ``dt_s``, fewer than 2 samples. The
        message starts with the file and gives the line number (and data row).
    """
    label = os.fspath(path)
    file = Path(path)
    rows = _file_rows(file, label)
    header_line, header = rows[0]
    columns = [_normalise(c) for c in header]
    time_index = _find_column(columns, TIME_COLUMNS, label, header_line, header, "time")
    speed_columns = SPEED_MPS_COLUMNS + SPEED_KMH_COLUMNS
    speed_index = _find_column(columns, speed_columns, label, header_line, header, "speed")
    in_kmh = columns[speed_index] in SPEED_KMH_COLUMNS
    grade_index = next((i for i, c in enumerate(columns) if c in GRADE_COLUMNS), None)
    lines, times, speeds = _samples(rows, label, (time_index, speed_index), grade_index)

    if len(times) < 2:
        last = f"line {lines[0]}" if lines else f"line {header_line} (header only)"
        raise CycleError(f"{label}: {last}: a cycle needs at least 2 data rows, found {len(times)}")

    def locate(i: int) -> str:
        return f"line {lines[i]} (data row {i + 1})"

    time, speed = validate_samples(
        times,
        speeds,
        label,
        locate=locate,
        require_uniform=dt_s is None,
        speed_unit="km/h" if in_kmh else "m/s",
    )
    if in_kmh:
        speed = speed / KMH_PER_MPS
    source = str(file.resolve())
    return from_arrays(time, speed, name or file.stem, source=source, dt_s=dt_s, end=end)


def _file_rows(file: Path, label: str) -> list:
    """The (line number, fields) of the file's rows; refused when missing, unreadable or empty."""
    if not file.is_file():
        what = "is a directory, not a file" if file.is_dir() else "file not found"
        raise CycleError(f"{label}: {what}")
    try:
        with file.open(encoding="utf-8-sig", newline="") as stream:
            rows = list(_rows(stream))
    except UnicodeDecodeError as error:
        raise CycleError(f"{label}: not a UTF-8 text file ({error.reason})") from None
    except csv.Error as error:
        raise CycleError(f"{label}: malformed CSV ({error})") from None
    if not rows:
        raise CycleError(
            f"{label}: line 1: empty file (expected a header such as 'time_s,speed_mps')"
        )
    return rows


def _samples(rows: list, label: str, indices: tuple[int, int], grade_index: int | None):
    """Line numbers, times and speeds of the data rows (each field a number)."""
    header = rows[0][1]
    time_index, speed_index = indices
    lines: list[int] = []
    times: list[float] = []
    speeds: list[float] = []
    for row_number, (line, row) in enumerate(rows[1:], start=1):
        where = f"{label}: line {line} (data row {row_number})"
        if len(row) <= max(time_index, speed_index):
            raise CycleError(
                f"{where}: expected {len(header)} fields as in the header, found {len(row)}"
            )
        values = []
        for index in (time_index, speed_index):
            text = row[index].strip()
            try:
                values.append(float(text))
            except ValueError:
                raise CycleError(
                    f"{where}: column {header[index].strip()!r}: {text!r} is not a number"
                ) from None
        if grade_index is not None:
            _check_flat(row, grade_index, header, where)
        lines.append(line)
        times.append(values[0])
        speeds.append(values[1])
    return lines, times, speeds


def _rows(stream):
    """Yield (line number, fields) of the non-blank, non-comment rows."""
    reader = csv.reader(stream)
    for row in reader:
        if not row or all(not field.strip() for field in row):
            continue
        if row[0].lstrip().startswith("#"):
            continue
        yield reader.line_num, row


def _check_flat(row: list[str], index: int, header: list[str], where: str) -> None:
    """Refuse a non-zero (or unreadable) road grade: the model has no grade force."""
    text = row[index].strip() if index < len(row) else ""
    try:
        grade = float(text) if text else 0.0
    except ValueError:
        grade = float("nan")
    if grade != 0.0:
        raise CycleError(
            f"{where}: column {header[index].strip()!r} is {text!r}: hevopt's model is "
            "flat-road (no grade force) and would ignore it; remove the column or set it to 0"
        )


def _find_column(
    columns: list[str],
    accepted: tuple[str, ...],
    label: str,
    line: int,
    header: list[str],
    what: str,
) -> int:
    matches = [i for i, c in enumerate(columns) if c in accepted]
    found = [c.strip() for c in header]
    if len(matches) == 1:
        return matches[0]
    where = f"{label}: line {line} (header)"
    if matches:
        names = [found[i] for i in matches]
        raise CycleError(f"{where}: more than one {what} column: {names}")
    hint = ""
    if what == "speed" and any(c in _UNITLESS_SPEED for c in columns):
        hint = " (a speed column must state its unit)"
    raise CycleError(
        f"{where}: no {what} column{hint}; found {found}; accepted: {', '.join(accepted)}"
    )
