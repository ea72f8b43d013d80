"""Writing result files: one atomic write, one JSON conversion, CSV text.

Every file headway writes goes through :func:`atomic_write_bytes`: the data goes to a temporary
file in the target's folder, is flushed to disk (``fsync``), then renamed over the target, so a
reader never sees a half-written file and a crash leaves the old file or the new one. The
temporary file is created with mode ``0o666`` filtered by the process umask, so results get the
permissions of any other file the user creates (``0o644`` under the usual umask ``022``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import secrets
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["atomic_write_bytes", "atomic_write_folder", "atomic_write_json", "atomic_write_text",
           "csv_text", "json_ready"]


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically and durably (module doc); creates the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    # os.open applies the umask to 0o666, as open() does for any new file (mkstemp would not:
    # it creates 0o600 whatever the umask).
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    """Make the rename durable too (not every platform can open a folder)."""
    try:
        dir_fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def atomic_write_folder(folder: Path | str, files: Mapping[str, str]) -> None:
    """Create the folder ``folder`` holding ``files`` (name -> UTF-8 text) all at once: they are
    written (through :func:`atomic_write_bytes`) into a temporary folder beside it, which is then
    renamed, so an error leaves nothing behind. The folder honours the umask.

    Raises:
        FileExistsError: ``folder`` exists and is not an empty folder.
    """
    folder = Path(folder)
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise FileExistsError(f"{folder} exists and is not an empty folder")
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.with_name(f".{folder.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    tmp.mkdir()  # mode 0o777 filtered by the umask, like any new folder
    try:
        for name, text in files.items():
            atomic_write_bytes(tmp / name, text.encode("utf-8"))
        if folder.exists():
            folder.rmdir()
        os.replace(tmp, folder)
    except BaseException:
        for child in tmp.iterdir() if tmp.exists() else ():
            child.unlink(missing_ok=True)
        if tmp.exists():
            tmp.rmdir()
        raise
    _fsync_dir(folder.parent)


def atomic_write_text(path: Path | str, text: str) -> None:
    """UTF-8 text through :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path | str, obj: Any) -> None:
    """``obj`` as indented JSON (through :func:`json_ready`), atomically."""
    atomic_write_text(path, json.dumps(json_ready(obj), indent=2, sort_keys=False) + "\n")


def json_ready(obj: Any) -> Any:
    """``obj`` with everything JSON cannot hold made plain: numpy scalars and arrays become
    numbers and lists, tuples become lists, mapping keys strings, and non-finite floats
    ``None`` (strict JSON has no NaN or infinity)."""
    if isinstance(obj, Mapping):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def csv_text(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """CSV text with a header row."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()
