"""TOML out: new files written with tomli-w, existing files edited with tomlkit.

:func:`dumps` serialises a plain document (dicts, lists, str, bool, int, float; NumPy
scalars and arrays are converted) with ``tomli_w``: every key that is not a bare ASCII
key (``A-Za-z0-9_-``) is quoted, strings are escaped as TOML requires, floats are
written so that a read-back is exact (``nan`` and ``inf`` included).

:func:`edit` applies a document to the text of an existing file with ``tomlkit``:
comments, blank lines, key order, the user's formatting and every key the document
does not mention are kept; only values that changed are rewritten (a changed value
keeps its end-of-line comment); new keys and tables are appended. A key of the file that the document does not hold
stays, unless ``delete(path)`` says otherwise for its path (a tuple of key names): that
is how a caller removes an optional key it no longer has.

:func:`write_toml` picks one of the two: it edits the file when it exists, writes a new
one otherwise, and replaces the file atomically.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import tomli_w

from .csvio import atomic_write_text


def plain(v):
    """``v`` with NumPy scalars and arrays turned into Python values (dict order kept)."""
    if isinstance(v, dict):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [plain(x) for x in list(v)]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, str):
        return str(v)
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


#: A value that tomli-w wrote as an array of one scalar per line (no bracket inside an item).
_MULTILINE_ARRAY = re.compile(r"= \[\n((?:[ ]+[^\[\]\n]+,\n)+)\]$", re.MULTILINE)


def _one_line_arrays(text: str) -> str:
    """Put each array of scalars that tomli-w spread over lines on one line: ``[1.0, 0.0, 0.0]``."""
    return _MULTILINE_ARRAY.sub(
        lambda m: "= [" + ", ".join(x.strip(" ")[:-1] for x in m.group(1)[:-1].split("\n")) + "]", text)


def dumps(doc: dict) -> str:
    """Serialise ``doc`` (a dict of values and tables) to TOML text with ``tomli_w``.

    tomli-w writes every array one item per line; arrays of scalars are put back on one
    line (quaternions and vectors read as ``[1.0, 0.0, 0.0, 0.0]``).
    """
    return _one_line_arrays(tomli_w.dumps(plain(doc)))


def _same(a, b) -> bool:
    """Equal as TOML values (NaN equals NaN; ``1`` and ``1.0`` differ: their types differ)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if type(a) is not type(b):
        return False
    if isinstance(a, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _merge(node, new: dict, delete, path: tuple = ()) -> None:
    import tomlkit
    from tomlkit.items import InlineTable, Table
    for k, v in new.items():
        if k in node:
            old = node[k]
            if isinstance(v, dict) and isinstance(old, (Table, InlineTable, dict)):
                _merge(old, v, delete, path + (k,))
                continue
            old_plain = old.unwrap() if hasattr(old, "unwrap") else old
            if _same(old_plain, v):
                continue  # unchanged: keep the user's spelling of it
            item = tomlkit.item(v)
            trivia = getattr(old, "trivia", None)
            if trivia is not None and trivia.comment and hasattr(item, "trivia"):
                item.trivia.comment_ws = trivia.comment_ws or "  "
                item.trivia.comment = trivia.comment
            node[k] = item
        else:
            node[k] = v
    for k in [k for k in node.keys() if k not in new and delete(path + (k,))]:
        del node[k]


def _keep(path: tuple) -> bool:
    return False


def edit(text: str, doc: dict, delete=_keep) -> str:
    """Apply ``doc`` to the TOML ``text`` of an existing file, keeping what the user wrote.

    Parameters
    ----------
    text : str
        The file's current content (valid TOML).
    doc : dict
        The values it should hold (the same shape :func:`dumps` takes).
    delete : callable, optional
        ``delete(path) -> bool`` for each key of the file that ``doc`` does not hold, its
        path a tuple of key names (``("camera", "frames")``); True deletes it. Default: keep
        every such key.

    Returns
    -------
    str
        The edited text.
    """
    import tomlkit
    tree = tomlkit.parse(text)
    _merge(tree, plain(doc), delete)
    return tomlkit.dumps(tree)


def write_toml(path, doc: dict, delete=_keep, edit_existing: bool = True) -> str:
    """Write ``doc`` to ``path`` atomically: edit the file (:func:`edit`) when it exists and
    ``edit_existing``, write a new one (:func:`dumps`) otherwise. Returns the text written."""
    path = Path(path)
    if edit_existing and path.is_file():
        text = edit(path.read_text(encoding="utf-8-sig"), doc, delete)
    else:
        text = dumps(doc)
    atomic_write_text(path, text)
    return text
