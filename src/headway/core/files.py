"""Writing result files: one atomic write, one run-folder rule, one JSON conversion, CSV text.

Every file headway writes goes through :func:`atomic_write_bytes`: the data goes to a temporary
file in the target's folder, is flushed to disk (``fsync``), then renamed over the target, so a
reader never sees a half-written file and a crash leaves the old file or the new one. The
temporary file is created with mode ``0o666`` filtered by the process umask, so results get the
permissions of any other file the user creates (``0o644`` under the usual umask ``022``).

Every command that writes a run folder does so through :func:`staged_folder`: into a
temporary folder beside it, renamed at the end, so the folder is whole or absent; a folder
that already holds files is refused unless the user forces it (and then replaced whole).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import secrets
import shutil
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FolderInUseError", "Interrupted", "atomic_write_bytes", "atomic_write_folder",
           "atomic_write_json", "atomic_write_text", "check_out_folder", "csv_text", "json_ready",
           "staged_folder"]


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


class FolderInUseError(FileExistsError):
    """An output folder that already holds files (another run's) and may not be replaced."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C while a run folder was being made; the message says what was kept."""

    @classmethod
    def nothing_written(cls, folder: Path | str | None) -> Interrupted:
        """Ctrl-C before anything of the run folder ``folder`` (None: no folder) was kept."""
        if folder is None:
            return cls("nothing written")
        folder = Path(folder)
        kept = f"{folder} is as it was" if folder.exists() else f"{folder} was not created"
        return cls(f"nothing written: {kept}")


def check_out_folder(folder: Path | str, force: bool = False) -> None:
    """Raise unless ``folder`` can take a new run: it does not exist, is an empty folder, or
    ``force`` is given (then :func:`staged_folder` replaces it whole).

    Raises:
        FolderInUseError: ``folder`` is a file, or a folder with files in it and no ``force``.
    """
    folder = Path(folder)
    if not folder.exists():
        return
    if not folder.is_dir():
        raise FolderInUseError(f"{folder} exists and is not a folder")
    if force:
        return
    names = sorted(p.name for p in folder.iterdir())
    if names:
        shown = ", ".join(names[:4]) + (f" and {len(names) - 4} more" if len(names) > 4 else "")
        raise FolderInUseError(
            f"{folder} already holds files ({shown}); give --force to replace the folder, or "
            "another --out")


def _sibling(folder: Path, tag: str) -> Path:
    return folder.with_name(f".{folder.name}.{tag}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


@contextmanager
def staged_folder(folder: Path | str, force: bool = False) -> Iterator[Path]:
    """The one way a command writes a run folder: whole or not at all.

    Yields a new temporary folder beside ``folder`` to write every file into; when the block
    ends without an error, the temporary folder is renamed to ``folder`` (an existing
    ``folder``, allowed only with ``force``, is replaced whole, so no file of an earlier run
    stays beside the new ones). On any error, Ctrl-C included, the temporary folder is
    deleted and ``folder`` is left as it was; Ctrl-C is re-raised as :class:`Interrupted`,
    whose message says so. Folders honour the umask.

    Raises:
        FolderInUseError: see :func:`check_out_folder` (checked before anything is written).
        Interrupted: Ctrl-C inside the block.
    """
    folder = Path(folder)
    check_out_folder(folder, force)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = _sibling(folder, "new")
    tmp.mkdir()  # mode 0o777 filtered by the umask, like any new folder
    try:
        yield tmp
        _replace_folder(tmp, folder)
    except KeyboardInterrupt:
        shutil.rmtree(tmp, ignore_errors=True)
        raise Interrupted.nothing_written(folder) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(folder.parent)


def _replace_folder(tmp: Path, folder: Path) -> None:
    """Rename ``tmp`` to ``folder``; an existing ``folder`` is moved aside first and deleted
    after (put back if the rename fails)."""
    if not folder.exists():
        os.replace(tmp, folder)
        return
    old = _sibling(folder, "old")
    os.replace(folder, old)
    try:
        os.replace(tmp, folder)
    except BaseException:
        os.replace(old, folder)
        raise
    shutil.rmtree(old, ignore_errors=True)


def atomic_write_folder(folder: Path | str, files: Mapping[str, str], force: bool = False) -> None:
    """Create the folder ``folder`` holding ``files`` (name -> UTF-8 text) all at once, through
    :func:`staged_folder` (an error leaves nothing behind).

    Raises:
        FolderInUseError: ``folder`` exists and is not an empty folder (and no ``force``).
    """
    with staged_folder(folder, force) as tmp:
        for name, text in files.items():
            atomic_write_bytes(tmp / name, text.encode("utf-8"))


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
