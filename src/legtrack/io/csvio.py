"""Numeric CSV files with a fixed header: strict reading, atomic deterministic writing.

Errors name the file, the line (1-based, the header is line 1) and the column.
"""
from __future__ import annotations

import difflib
import io
import math
import os
import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import InputError, Problem

_EMPTY = re.compile(r"(?<=,)(?=,|$)|^(?=,)", re.M)


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise InputError(str(path), "", "missing file")
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise InputError(str(path), "", f"cannot read the file ({e.strerror})") from None
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise InputError(str(path), f"line {line}", "not UTF-8 text (expected a plain comma-separated file)") from None


def _header_problem(path: Path, first_line: str, header, columns):
    """The :class:`Problem` of a header that is not exactly ``columns`` (or None)."""
    if header == list(columns):
        return None
    if len(header) == 1 and (";" in first_line or "\t" in first_line):
        detail = "the header is not comma-separated (semicolons or tabs?)"
    else:
        missing = [c for c in columns if c not in header]
        extra = [h for h in header if h not in columns]
        misnamed: dict = {}
        for c in missing:
            close = difflib.get_close_matches(c, [h for h in extra if h not in misnamed.values()], n=1, cutoff=0.6)
            if close:
                misnamed[c] = close[0]
        parts = [f"missing column {c}" + (f" (found {misnamed[c]!r}: misnamed?)" if c in misnamed else "")
                 for c in missing]
        parts += [f"unexpected column {h!r}" for h in extra if h not in misnamed.values()]
        if not parts:
            dup = sorted({h for h in header if header.count(h) > 1})
            parts = [f"duplicate column(s) {', '.join(dup)}"] if dup else ["columns in the wrong order"]
        detail = "; ".join(parts)
    return Problem(str(path), "line 1", f"{detail}: expected the header {','.join(columns)}")


def read_numeric_csv(path, columns, allow_empty=(), min_rows: int = 1, problems: list | None = None):
    """Read a CSV whose header must be exactly ``columns``.

    Parameters
    ----------
    path : path
    columns : sequence of str
        The expected header, in order.
    allow_empty : sequence of str
        Columns whose cells may be empty (read as NaN). ``nan`` is accepted in any column.
    min_rows : int
        Fewest data rows accepted.
    problems : list, optional
        Collecting mode: append every :class:`~legtrack.errors.Problem` (see
        :func:`parse_numeric_csv`) instead of raising, and return what could be read.

    Returns
    -------
    ndarray (N, len(columns)) float64
        ``None`` in collecting mode when the file or its header cannot be used.

    Raises
    ------
    InputError
        In the default (strict) mode, for the first problem, naming file, line and column.
    """
    data, _, found = parse_numeric_csv(path, columns, allow_empty, min_rows)
    if problems is not None:
        problems.extend(found)
        return data
    if found:
        raise InputError.from_problems(found[:1])
    return data


#: Bad cells reported one by one per file before a summary line.
MAX_CELL_PROBLEMS = 20


def parse_numeric_csv(path, columns, allow_empty=(), min_rows: int = 1):
    """Parse a numeric CSV and collect every problem instead of stopping at the first.

    Returns
    -------
    data : ndarray (N, C) or None
        Unreadable cells are NaN; ``None`` when the file or its header cannot be used.
    unreadable : ndarray (N, C) bool or None
        Cells that were not numbers (or empty where a number is required), and every cell
        of a row with the wrong number of values.
    problems : list of Problem
        At most :data:`MAX_CELL_PROBLEMS` cell problems, then one line with the count.
    """
    path = Path(path)
    columns = list(columns)
    try:
        text = _read_text(path).replace("\r\n", "\n").replace("\r", "\n")
    except InputError as e:
        return None, None, list(e.problems)
    lines = text.split("\n")
    while lines and lines[-1].strip() == "":
        lines.pop()
    if not lines:
        return None, None, [Problem(str(path), "", f"empty file: expected the header {','.join(columns)}")]
    header = [h.strip() for h in lines[0].split(",")]
    p = _header_problem(path, lines[0], header, columns)
    if p is not None:
        return None, None, [p]
    body = lines[1:]
    if len(body) < min_rows:
        return None, None, [Problem(str(path), "", f"expected at least {min_rows} data row(s), found {len(body)}")]
    fast = "\n".join(body)
    if allow_empty:
        fast = _EMPTY.sub("nan", fast)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = np.loadtxt(io.StringIO(fast), delimiter=",", dtype=float, ndmin=2, comments=None)
        if a.shape == (len(body), len(columns)):
            return a, np.zeros(a.shape, bool), []
    except ValueError:
        pass
    return _read_slow(path, body, columns, set(allow_empty))


def _read_slow(path: Path, body, columns, allow_empty):
    """Cell-by-cell parse collecting every bad cell."""
    out = np.full((len(body), len(columns)), np.nan)
    unreadable = np.zeros(out.shape, bool)
    found = []
    for i, line in enumerate(body):
        cells = line.split(",")
        lineno = i + 2
        if len(cells) != len(columns):
            found.append(Problem(str(path), f"line {lineno}",
                                 f"expected {len(columns)} comma-separated values, found {len(cells)}"))
            unreadable[i] = True
            continue
        for j, cell in enumerate(cells):
            s = cell.strip()
            if s == "":
                if columns[j] not in allow_empty:
                    found.append(Problem(str(path), f"line {lineno}, column {columns[j]}",
                                         "empty cell: expected a number"))
                    unreadable[i, j] = True
                continue
            try:
                out[i, j] = float(s)
            except ValueError:
                found.append(Problem(str(path), f"line {lineno}, column {columns[j]}",
                                     f"expected a number, got {s[:40]!r}"))
                unreadable[i, j] = True
    if len(found) > MAX_CELL_PROBLEMS:
        rest = len(found) - MAX_CELL_PROBLEMS
        found = found[:MAX_CELL_PROBLEMS] + [Problem(str(path), found[MAX_CELL_PROBLEMS].where,
                                                     f"... and {rest} more unreadable cells or rows")]
    return out, unreadable, found


def format_table(data, formats, separators, nonfinite=None) -> list:
    """The rows of a numeric table as text, one string a row (no line ends).

    Each cell is ``format % value`` (printf-style, e.g. ``"%.9g"``, ``"%d"``), the cells of a row
    joined by ``separators``; the whole row is formatted by one ``%`` operation on the row's
    Python floats, which gives the same text as formatting each value on its own
    (``f"{x:.9g}" == "%.9g" % x``), at a third of the cost.

    Parameters
    ----------
    data : array (N, K)
    formats : str or sequence of K str
        One printf-style format for every column, or one per column.
    separators : str or sequence of K - 1 str
        What goes between the cells: one string, or one per gap.
    nonfinite : str or sequence of K (str or None), optional
        The text of a NaN or infinite cell instead of its format (e.g. ``""``, ``"NaN"``), for
        every column or one per column; None: the format's own (``nan``, ``inf``).

    Returns
    -------
    list of N str
    """
    a = np.asarray(data, float)
    if a.ndim != 2:
        raise ValueError(f"data must be (N, K), got shape {a.shape}")
    k = a.shape[1]
    fmts = [formats] * k if isinstance(formats, str) else list(formats)
    seps = [separators] * max(k - 1, 0) if isinstance(separators, str) else list(separators)
    subs = [nonfinite] * k if nonfinite is None or isinstance(nonfinite, str) else list(nonfinite)
    if len(fmts) != k or len(seps) != max(k - 1, 0) or len(subs) != k:
        raise ValueError(f"{k} columns need {k} formats, {max(k - 1, 0)} separators and {k} non-finite texts")
    row = "".join(f + s for f, s in zip(fmts, seps + [""]))
    rows = a.tolist()
    cols = [j for j in range(k) if subs[j] is not None]
    bad = ~np.isfinite(a[:, cols])
    bad_rows = bad.any(axis=1).tolist() if cols else [False] * len(rows)
    if not any(bad_rows):
        return [row % tuple(r) for r in rows]
    out = []
    for r, br in zip(rows, bad_rows):
        if not br:
            out.append(row % tuple(r))
            continue
        cells = [f % x if sub is None or math.isfinite(x) else sub for f, x, sub in zip(fmts, r, subs)]
        out.append("".join(c + s for c, s in zip(cells, seps + [""])))
    return out


def format_rows(data: np.ndarray, int_columns=(), empty_nan: bool = False, digits: int = 9) -> str:
    """Deterministic text for numeric rows: ``%.{digits}g``, integers as integers (the text of
    ``np.savetxt(..., delimiter=",", fmt=...)``, each line ended by a newline)."""
    data = np.asarray(data, float)
    fmt = ["%d" if j in int_columns else f"%.{digits}g" for j in range(data.shape[1])]
    lines = format_table(data, fmt, ",")
    s = "".join(line + "\n" for line in lines)
    if empty_nan:
        s = re.sub(r"(?<=,)nan(?=,|\n)", "", s)
    return s


def write_numeric_csv(path, columns, data, int_columns=(), empty_nan: bool = False, digits: int = 9) -> None:
    """Write header + rows atomically (a temporary file renamed into place)."""
    text = ",".join(columns) + "\n" + format_rows(data, int_columns, empty_nan, digits)
    atomic_write_text(path, text)


def atomic_write_text(path, text: str) -> None:
    """Write a UTF-8 text file so that readers see the old file or the new one, never a part.

    Creates the parent folder. The temporary file sits beside the target and is renamed
    over it (``os.replace``) after an ``fsync``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def check_time_column(path, time_s: np.ndarray, line_of=lambda i: i + 2, column: str = "time_s") -> None:
    """Raise :class:`InputError` unless ``time_s`` is finite and strictly increasing.

    ``line_of(i)`` gives the file line of sample ``i`` (default: after a one-line header).
    """
    t = np.asarray(time_s, float)
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise InputError(str(path), f"line {line_of(bad[0])}, column {column}", "expected a finite time in seconds")
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        i = bad[0] + 1
        what = "duplicate" if d[bad[0]] == 0 else "decreasing"
        raise InputError(str(path), f"line {line_of(i)}, column {column}",
                         f"{what} timestamp {t[i]:.9g} after {t[i - 1]:.9g}: expected strictly increasing time")
