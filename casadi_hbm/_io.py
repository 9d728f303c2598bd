"""Writing files: the one JSON writer and the one atomic-write helper of the package.

- :func:`jsonable` / :func:`to_json` / :func:`write_json`: plain JSON from the package's results
  (dicts, lists, tuples, NumPy scalars and arrays); a non-finite float (NaN, +-inf) is written as
  ``null``, never as the bare ``NaN`` that ``json.dumps`` would write and strict readers refuse.
- :func:`atomic_write` (bytes or text) and :func:`atomic_path` (for writers that take a path):
  the data goes to a temporary file in the target's folder, is flushed and fsync'ed, and
  ``os.replace`` puts it at the path, so a reader (or a rerun after ``kill -9``) sees the old
  file or the new one, never half of one.  The new file has the mode ``open()`` would give it
  (0o666 less the user's umask: the temporary file is created with mode 0o666 and the kernel
  applies the umask; the umask itself is never read or changed, so other threads writing files
  meanwhile are not affected).
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
from pathlib import Path

import numpy as np


def jsonable(v, nonfinite=None):
    """``v`` as plain JSON data: dict keys as strings, tuples and arrays as lists, NumPy scalars
    as Python ones, non-finite floats as ``nonfinite`` (None: JSON null; ``"keep"``: left as
    the float, for plain Python data that is not written as JSON); anything else that
    converts to float as a float, else its ``str``."""
    if isinstance(v, dict):
        return {str(k): jsonable(x, nonfinite) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x, nonfinite) for x in v]
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist(), nonfinite)
    if isinstance(v, str) or v is None:
        return v
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return f if math.isfinite(f) or nonfinite == "keep" else nonfinite


def to_json(v, indent=None) -> str:
    """One JSON text of ``v`` (:func:`jsonable`; one line unless ``indent`` is given)."""
    return json.dumps(jsonable(v), indent=indent, allow_nan=False)


def write_json(path, v, indent=1):
    """Write ``v`` as JSON (:func:`to_json`) at ``path``, atomically; returns the plain data
    written (:func:`jsonable` of ``v``)."""
    data = jsonable(v)
    atomic_write(path, json.dumps(data, indent=indent, allow_nan=False))
    return data


def _create(folder: Path, name: str) -> Path:
    """A new empty file next to the target, created with mode 0o666 (less the umask)."""
    while True:
        tmp = folder / f".{name}.{secrets.token_hex(6)}.tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:             # practically never: 48 random bits
            continue
        os.close(fd)
        return tmp


def _fsync_dir(folder: Path):
    """Make a rename in ``folder`` durable (best effort: not every file system allows it)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path):
    """A temporary path in the folder of ``path`` for a writer that takes a path; when the block
    ends without an exception the file is fsync'ed and moved to ``path`` (``os.replace``),
    otherwise it is removed and ``path`` is untouched.  The temporary name ends in ``.tmp``:
    the writer must write exactly at the path it is given.  A symbolic link is followed (its
    target is written, as ``open()`` would), never replaced by a file."""
    path = Path(os.path.realpath(path))
    folder = path.parent
    tmp = _create(folder, path.name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(folder)


def atomic_write(path, data):
    """Write ``data`` (bytes, or text written as UTF-8) at ``path`` atomically
    (:func:`atomic_path`)."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
