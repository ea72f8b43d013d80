"""Zone connectors and placeholder numbers: links that a static assignment never congests, made
into links the dynamic model can carry (``docs/networks.md``, "Connectors and placeholders").

A static (BPR) model never congests a link whose ``b`` is 0, so files of the TNTP collection give
such links any capacity and often no length: capacity 1 (Barcelona, Winnipeg), 999,999 and
length 0 (the Berlin networks). The dynamic model takes a capacity literally: 1 veh/h passes one
car an hour, and a link of length 0 holds no vehicle. The rules, per *placeholder* link (``b =
0``, capacity at or below ``placeholder_capacity_low_vph`` or at or above
``placeholder_capacity_high_vph``):

1. **Capacity**: what the real links at its ends can feed it or take from it, ``max(Σ C of the
   real links into its tail, Σ C of the real links out of its head)``, at least
   ``capacity_per_lane_vph``: a connector is never the bottleneck.
2. **Length and time** (every link whose length is 0): ``length = t0 × connector_speed_kph``
   when its free-flow time ``t0`` is positive, else ``connector_length_m`` with ``t0 = length /
   connector_speed_kph``.

When *every* link's capacity is a placeholder and the file's ``b`` holds ``b / C^power`` (the
Winnipeg README says so), the capacity of a link with ``b > 0`` is ``(placeholder_b_reference /
b)^(1 / power)``. :func:`suspicious_links` names the links that still look wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headway.networks.options import ImportOptions

__all__ = ["Repaired", "capacity_from_b", "placeholder_mask", "repair_links", "suspicious_links"]

#: Speeds above this are reported by name [m/s] (200 km/h).
SUSPICIOUS_SPEED_MPS = 200.0 / 3.6
#: A link whose capacity is below this fraction of the median of its neighbours' is reported.
SUSPICIOUS_CAPACITY_RATIO = 0.1
#: Links named per kind of suspicion in a note.
_SHOWN = 5


@dataclass(frozen=True, eq=False)
class Repaired:
    """Link arrays after the connector rules, with what was changed (``what`` lines count
    links, as :class:`headway.networks.build.Adjustment`)."""

    length_m: np.ndarray
    free_flow_time_s: np.ndarray
    capacity_vps: np.ndarray
    changes: tuple[tuple[int, str], ...]


def placeholder_mask(capacity_vph: np.ndarray, b: np.ndarray | None,
                     o: ImportOptions) -> tuple[np.ndarray, list[tuple[int, str]]]:
    """(L,) whether each link's capacity is a placeholder, and the count per reason."""
    low = capacity_vph <= o.placeholder_capacity_low_vph
    high = capacity_vph >= o.placeholder_capacity_high_vph
    free = np.zeros_like(low) if b is None else (b <= 0)
    reasons = [(int(free.sum()), "b = 0 (never congested in the static model)"),
               (int((low & ~free).sum()),
                f"capacity <= {o.placeholder_capacity_low_vph:g} veh/h (a placeholder)"),
               (int((high & ~free & ~low).sum()),
                f"capacity >= {o.placeholder_capacity_high_vph:,.0f} veh/h (a placeholder)")]
    return low | high | free, [(n, why) for n, why in reasons if n]


def capacity_from_b(capacity_vph: np.ndarray, b: np.ndarray, power: np.ndarray,
                    o: ImportOptions) -> tuple[np.ndarray, int]:
    """Capacities [veh/h] recovered from ``b = b_ref / C^power`` when every capacity is a
    placeholder at or below ``placeholder_capacity_low_vph``; the number of links recovered
    (0: the file's capacities are kept)."""
    if capacity_vph.size == 0 or not (capacity_vph <= o.placeholder_capacity_low_vph).all():
        return capacity_vph, 0
    ok = (b > 0) & (power > 0)
    out = capacity_vph.astype(np.float64).copy()
    out[ok] = (o.placeholder_b_reference / b[ok]) ** (1.0 / power[ok])
    return out, int(ok.sum())


def repair_links(num_nodes: int, link_from: np.ndarray, link_to: np.ndarray,
                 length_m: np.ndarray, free_flow_time_s: np.ndarray, capacity_vps: np.ndarray,
                 placeholder: np.ndarray, o: ImportOptions) -> Repaired:
    """Apply the module's rules 1 and 2 (``placeholder`` from :func:`placeholder_mask`)."""
    L = length_m.astype(np.float64).copy()
    t0 = free_flow_time_s.astype(np.float64).copy()
    C = capacity_vps.astype(np.float64).copy()
    changes: list[tuple[int, str]] = []
    real = ~placeholder
    if placeholder.any():
        into = np.bincount(link_to[real], weights=C[real], minlength=num_nodes)
        out = np.bincount(link_from[real], weights=C[real], minlength=num_nodes)
        floor = o.capacity_per_lane_vph / 3600.0
        C[placeholder] = np.maximum(np.maximum(into[link_from], out[link_to]), floor)[placeholder]
        changes.append((int(placeholder.sum()), (
            "links: placeholder capacity replaced by the connector rule: max(capacity into its "
            "tail, capacity out of its head) over real links, at least "
            f"{o.capacity_per_lane_vph:g} veh/h")))
    v = o.connector_speed_kph / 3.6
    zero = L <= 0
    timed = zero & (t0 > 0)
    L[timed] = t0[timed] * v
    untimed = zero & ~timed
    L[untimed] = o.connector_length_m
    t0[untimed] = o.connector_length_m / v
    if timed.any():
        changes.append((int(timed.sum()), (
            f"links: length 0 set to free-flow time x {o.connector_speed_kph:g} km/h")))
    if untimed.any():
        changes.append((int(untimed.sum()), (
            f"links: length 0 and free-flow time 0 set to {o.connector_length_m:g} m at "
            f"{o.connector_speed_kph:g} km/h")))
    return Repaired(L, t0, C, tuple(changes))


def suspicious_links(link_ids: tuple[str, ...], link_from: np.ndarray, link_to: np.ndarray,
                     capacity_vps: np.ndarray, speed_mps: np.ndarray,
                     placeholder: np.ndarray | None = None) -> list[str]:
    """Notes naming the links that still look wrong: capacity below
    :data:`SUSPICIOUS_CAPACITY_RATIO` of the median of its neighbours' (the links into its tail
    and out of its head), or a free-flow speed above :data:`SUSPICIOUS_SPEED_MPS`."""
    n_links = len(link_ids)
    real = np.ones(n_links, dtype=bool) if placeholder is None else ~placeholder
    num_nodes = int(max(link_from.max(initial=-1), link_to.max(initial=-1))) + 1
    into: list[list[int]] = [[] for _ in range(num_nodes)]
    out: list[list[int]] = [[] for _ in range(num_nodes)]
    for i in np.flatnonzero(real).tolist():
        into[int(link_to[i])].append(i)
        out[int(link_from[i])].append(i)
    low: list[tuple[float, int, float]] = []
    for i in np.flatnonzero(real).tolist():
        nb = [j for j in into[int(link_from[i])] + out[int(link_to[i])] if j != i]
        if not nb:
            continue
        med = float(np.median(capacity_vps[nb]))
        if capacity_vps[i] < SUSPICIOUS_CAPACITY_RATIO * med:
            low.append((capacity_vps[i] / med, i, med))
    notes = []
    if low:
        low.sort()
        names = ", ".join(f"{link_ids[i]} ({capacity_vps[i] * 3600:,.0f} against "
                          f"{med * 3600:,.0f} veh/h)" for _, i, med in low[:_SHOWN])
        more = f" and {len(low) - _SHOWN} more" if len(low) > _SHOWN else ""
        notes.append(f"{len(low):,} links have a capacity below {SUSPICIOUS_CAPACITY_RATIO:g} x "
                     f"the median of their neighbours': {names}{more}; kept")
    fast = np.flatnonzero(real & (speed_mps > SUSPICIOUS_SPEED_MPS))
    if fast.size:
        order = fast[np.argsort(-speed_mps[fast], kind="stable")]
        names = ", ".join(f"{link_ids[i]} ({speed_mps[i] * 3.6:,.0f} km/h)"
                          for i in order[:_SHOWN].tolist())
        more = f" and {fast.size - _SHOWN} more" if fast.size > _SHOWN else ""
        notes.append(f"{fast.size:,} links have a free-flow speed above "
                     f"{SUSPICIOUS_SPEED_MPS * 3.6:.0f} km/h: {names}{more}; kept")
    return notes
