"""Headway-schedule CSV files (``headway simulate --headway schedule.csv``, written by
``headway optimize``).

Rows ``step,link,av_headway_m``; a row sets the AV headway [m] of ``link`` from ``step`` on, held
until the next row for that link. Links without a row at step 0 start at the human headway.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from headway.core.arrays.params import Params
from headway.core.files import csv_text

__all__ = ["SCHEDULE_HEADER", "ScheduleError", "read_schedule_csv", "schedule_to_csv"]

SCHEDULE_HEADER = ("step", "link", "av_headway_m")


def schedule_to_csv(schedule_m: np.ndarray, params: Params) -> str:
    """CSV text of a (T, L) headway schedule [m]: one row per link whenever its value changes."""
    sched = np.asarray(schedule_m, dtype=float)
    ids = params.network.link_ids
    rows = []
    for li, lid in enumerate(ids):
        prev = None
        for k in range(sched.shape[0]):
            v = float(sched[k, li])
            if prev is None or v != prev:
                rows.append((k, lid, repr(v)))
                prev = v
    rows.sort(key=lambda r: (r[0], ids.index(r[1])))
    return csv_text(SCHEDULE_HEADER, rows)


class ScheduleError(ValueError):
    """A schedule CSV that cannot be used; the message names the file, the row and the reason."""


def read_schedule_csv(path: Path | str, params: Params) -> np.ndarray:
    """Read a schedule CSV into a (T, L) array of AV headways [m].

    Raises:
        ScheduleError: unknown link, step outside the horizon, non-numeric or non-finite value,
            missing columns.
    """
    path = Path(path)
    net = params.network
    T = params.horizon_steps
    lidx = {lid: i for i, lid in enumerate(net.link_ids)}
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScheduleError(f"{path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ScheduleError(f"{path}: not UTF-8 text") from None
    reader = csv.DictReader(io.StringIO(text))
    if reader.fieldnames is None or any(c not in reader.fieldnames for c in SCHEDULE_HEADER):
        raise ScheduleError(f"{path}: header must contain {','.join(SCHEDULE_HEADER)}")
    changes: list[tuple[int, int, float]] = []
    for n, row in enumerate(reader, start=2):
        try:
            k = int(row["step"])
            v = float(row["av_headway_m"])
        except (TypeError, ValueError):
            raise ScheduleError(f"{path}: line {n}: step must be an integer and av_headway_m a number") from None
        if row["link"] not in lidx:
            raise ScheduleError(f"{path}: line {n}: unknown link {row['link']!r}")
        if not 0 <= k < T:
            raise ScheduleError(f"{path}: line {n}: step {k} outside the horizon 0..{T - 1}")
        if not np.isfinite(v) or v <= 0:
            raise ScheduleError(f"{path}: line {n}: av_headway_m must be a positive number, got {v}")
        changes.append((k, lidx[row["link"]], v))
    sched = np.empty((T, net.num_links))
    sched[:] = net.link_human_headway_m
    for li in range(net.num_links):
        for k, _, v in sorted(c for c in changes if c[1] == li):
            sched[k:, li] = v
    return sched
