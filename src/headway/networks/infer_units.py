"""Length and time units read from a file's own speeds, where neither its header nor the
collection documents them (``docs/networks.md``, "Units").

Every reading of the lengths as m, km, ft or mi and of the free-flow times as s, min or h gives
each link a free-flow speed; a reading is *plausible* when the median speed over the real links
(not placeholders, length and time > 0) is in :data:`PLAUSIBLE_MEDIAN_KPH`, 95% of them are
below :data:`PLAUSIBLE_P95_KPH`, and their median length is in :data:`PLAUSIBLE_MEDIAN_LENGTH_M`
(a road between two junctions). One plausible reading is used and reported with its evidence;
several are an error that lists them and asks for ``-o length_unit=... -o time_unit=...``; with
none, the reading nearest to the range is used and the note says so. Lengths that equal the free-flow times on every link carry no unit (the
SiouxFalls README says its lengths were set so): they are read as miles and minutes, 60 mph,
as the built-in ``siouxfalls``.
"""

from __future__ import annotations

import numpy as np

from headway.networks.options import LENGTH_UNITS_M, TIME_UNITS_S

__all__ = ["PLAUSIBLE_MEDIAN_KPH", "PLAUSIBLE_MEDIAN_LENGTH_M", "PLAUSIBLE_P95_KPH", "UnitsUnclear", "infer_units"]

#: Range of the median free-flow speed of a road network's links [km/h].
PLAUSIBLE_MEDIAN_KPH = (20.0, 120.0)
#: 95% of the links are below this free-flow speed [km/h].
PLAUSIBLE_P95_KPH = 200.0
#: Range of the median length of a road network's links [m].
PLAUSIBLE_MEDIAN_LENGTH_M = (10.0, 20_000.0)


class UnitsUnclear(ValueError):
    """More than one reading gives plausible speeds; the message lists them."""


def _readings(ratio: np.ndarray, lengths: tuple[str, ...], times: tuple[str, ...]
              ) -> list[tuple[str, str, float, float]]:
    q50, q95 = np.quantile(ratio, [0.5, 0.95])
    return [(lu, tu, q50 * LENGTH_UNITS_M[lu] / TIME_UNITS_S[tu] * 3.6,
             q95 * LENGTH_UNITS_M[lu] / TIME_UNITS_S[tu] * 3.6)
            for lu in lengths for tu in times]


def infer_units(length: np.ndarray, time: np.ndarray, evidence: np.ndarray,
                length_unit: str | None, time_unit: str | None) -> tuple[str, str, str]:
    """The (length unit, time unit, note with the evidence) of file values ``length`` and
    ``time``; ``length_unit`` / ``time_unit`` are known units (``None``: to infer); ``evidence``
    marks the links to judge by.

    Raises:
        UnitsUnclear: several readings are plausible (the message lists them), or no link has
            a positive length and time.
    """
    ok = evidence & (length > 0) & (time > 0)
    if length_unit is not None and time_unit is not None:
        return length_unit, time_unit, ""
    if not ok.any():
        raise UnitsUnclear("no link has a positive length and free-flow time to infer units from")
    ratio = length[ok] / time[ok]
    if np.allclose(ratio, 1.0, rtol=1e-6, atol=0.0) and length_unit in (None, "mi") \
            and time_unit in (None, "min"):
        return "mi", "min", (
            f"lengths equal the free-flow times on all {int(ok.sum()):,} real links, so they carry "
            "no unit: read as mi and min (60 mph), as the SiouxFalls README describes its own")
    lengths = (length_unit,) if length_unit is not None else tuple(LENGTH_UNITS_M)
    times = (time_unit,) if time_unit is not None else tuple(TIME_UNITS_S)
    readings = _readings(ratio, lengths, times)
    lo, hi = PLAUSIBLE_MEDIAN_KPH
    short, long = PLAUSIBLE_MEDIAN_LENGTH_M
    median_length = float(np.median(length[ok]))
    good = [r for r in readings if lo <= r[2] <= hi and r[3] <= PLAUSIBLE_P95_KPH
            and short <= median_length * LENGTH_UNITS_M[r[0]] <= long]
    rule = (f"median free-flow speed in [{lo:g}, {hi:g}] km/h, 95% below "
            f"{PLAUSIBLE_P95_KPH:g} km/h and median length in [{short:g}, {long:g}] m, over "
            f"{int(ok.sum()):,} real links (median length {median_length:g} in the file)")

    def shown(rs: list[tuple[str, str, float, float]]) -> str:
        return "; ".join(f"{lu} and {tu}: median {m:,.0f} km/h, 95% below {p:,.0f}"
                         for lu, tu, m, p in rs)

    if len(good) == 1:
        lu, tu, med, p95 = good[0]
        return lu, tu, (f"inferred from the file's speeds: median {med:.0f} km/h, 95% below "
                        f"{p95:.0f} km/h, median length {median_length * LENGTH_UNITS_M[lu]:,.0f}"
                        f" m; the only reading of {'/'.join(lengths)} x "
                        f"{'/'.join(times)} with {rule}")
    if not good:
        near = sorted(readings, key=lambda r: abs(np.log(max(r[2], 1e-300) / np.sqrt(lo * hi))))
        lu, tu, med, p95 = near[0]
        return lu, tu, (f"WARNING: no reading of the units gives plausible speeds ({rule}); "
                        f"used the nearest, median {med:,.0f} km/h, 95% below {p95:,.0f} km/h; "
                        f"check the file, or pass the units")
    raise UnitsUnclear(f"{len(good)} readings of the units give plausible speeds ({rule}): "
                       f"{shown(good)}")
