"""Days that differ: :class:`DayVariation` turns the nominal :class:`Params` into one day's.

A *day* is the nominal scenario with its demand profile changed, nothing else (the kernel,
the network and eqs. 1-8 are untouched; docs/control.md, "Days that differ"):

- **Demand per origin.** Every origin node o draws a factor ``s_o`` uniformly from
  ``origin_scale`` [dimensionless]; every OD pair w leaving o has its profile multiplied by it:
  ``q_w^day(t) = s_o q_w(t)``.
- **Peak shift.** One shift ``Δ`` is drawn uniformly from ``peak_shift_s`` [s] and rounded to a
  whole number of steps n = round(Δ / dt); every profile is moved by n steps:
  ``q_w^day(k dt) = q_w((k - n) dt)``, with no demand before the nominal profile begins (a
  later day starts later) and the last row held past its end (as :meth:`DemandSpec.rate_vps`
  holds the last rate). Demand that a shift would move out of the episode is kept: the OD's
  profile is scaled so that its vehicles over the horizon, ``Σ_{k<T} q_w^day(k dt) dt``, are
  ``s_o`` times the nominal ones. On a profile that starts at its peak (the TNTP imports:
  constant over the loading window from t = 0), an earlier day is therefore a shorter,
  denser window.

The arrays derived from the demand are rebuilt from the day's demand exactly as
:func:`headway.core.arrays.params.make_params` builds them: the split weights ω (the OD's demand of
each class over the horizon, plus δ), the packed OD table, which classes exist, and the split
of any initial vehicles over destinations. The day's :class:`Params` keeps the nominal one in
``nominal``, so that observations are normalised and rewards scaled by the nominal day.

Draws, from one ``numpy.random.Generator``: the origin factors in the order of the origins'
node indices (if ``origin_scale`` is set), then the shift (if ``peak_shift_s`` is set). The
same generator state gives the same day.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from headway.core.arrays.network import readonly_array
from headway.core.arrays.params import SPLIT_WEIGHT_FLOOR_VEH, Params, initial_vehicles_by_weight

__all__ = [
    "DEFAULT_ORIGIN_SCALE",
    "DEFAULT_PEAK_SHIFT_S",
    "TEST_SEED_START",
    "Day",
    "DayVariation",
    "day_params",
    "day_variation",
]

#: The first day seed of held-out test days: ``headway evaluate --days N`` takes seeds
#: TEST_SEED_START + j, as does a training run's test (``headway.rl.config``).
TEST_SEED_START = 2_000_000
#: The documented defaults of :class:`DayVariation` (the issue's example ranges).
DEFAULT_ORIGIN_SCALE = (0.8, 1.2)
DEFAULT_PEAK_SHIFT_S = (-900.0, 900.0)


def _pair(name: str, value: Sequence[float] | None, positive: bool) -> tuple[float, float] | None:
    if value is None:
        return None
    if isinstance(value, str):
        raise ValueError(f"{name} must be a pair (low, high), got the string {value!r}")
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high), got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
        raise ValueError(f"{name} must be finite with low <= high, got ({lo}, {hi})")
    if positive and lo <= 0.0:
        raise ValueError(f"{name} must be positive factors (0 < low <= high), got ({lo}, {hi})")
    return (lo, hi)


@dataclass(frozen=True)
class Day:
    """One drawn day.

    Attributes:
        od_factor: (W,) the factor of each OD pair's demand (its origin's ``s_o``) [-].
        shift_steps: the peak shift n [steps] (``shift_steps * dt_s`` seconds; > 0 is later).
        shift_s: the same in seconds [s].
    """

    od_factor: np.ndarray
    shift_steps: int
    shift_s: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary: the shift [s] and the mean, min and max OD factor [-]."""
        f = self.od_factor
        return {"peak_shift_s": self.shift_s,
                "demand_factor_mean": float(f.mean()) if f.size else 1.0,
                "demand_factor_min": float(f.min()) if f.size else 1.0,
                "demand_factor_max": float(f.max()) if f.size else 1.0}


@dataclass(frozen=True)
class DayVariation:
    """How days differ from the nominal one (module doc), validated on construction.

    Attributes:
        origin_scale: ``(low, high)`` of each origin's demand factor, 0 < low <= high
            [dimensionless]; ``None`` keeps every origin's demand. Default (0.8, 1.2).
        peak_shift_s: ``(low, high)`` of the shift of every demand profile [s] (> 0: later);
            ``None`` keeps the timing. Default (-900, 900): ±15 min.

    Raises:
        ValueError: a range that is not a finite pair with low <= high, or a factor <= 0.
    """

    origin_scale: tuple[float, float] | None = DEFAULT_ORIGIN_SCALE
    peak_shift_s: tuple[float, float] | None = DEFAULT_PEAK_SHIFT_S

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_scale",
                           _pair("origin_scale", self.origin_scale, positive=True))
        object.__setattr__(self, "peak_shift_s",
                           _pair("peak_shift_s", self.peak_shift_s, positive=False))

    @property
    def max_demand_factor(self) -> float:
        """The largest origin factor [-] (1 without ``origin_scale``)."""
        return self.origin_scale[1] if self.origin_scale is not None else 1.0

    def draw(self, params: Params, rng: np.random.Generator) -> Day:
        """Draw a day for the scenario of ``params`` (module doc for the order of the draws)."""
        base = params.nominal if params.nominal is not None else params
        net = base.network
        factor = np.ones(net.num_ods)
        if self.origin_scale is not None:
            origins, od_slot = np.unique(net.od_origin, return_inverse=True)
            per_origin = rng.uniform(*self.origin_scale, size=origins.size)
            factor = per_origin[od_slot.reshape(-1)]
        n = 0
        if self.peak_shift_s is not None:
            n = int(round(float(rng.uniform(*self.peak_shift_s)) / base.dt_s))
        return Day(od_factor=factor, shift_steps=n, shift_s=n * base.dt_s)

    def sample(self, params: Params, rng: np.random.Generator) -> tuple[Params, Day]:
        """A day drawn with ``rng`` and its :class:`Params` (:func:`day_params`)."""
        day = self.draw(params, rng)
        base = params.nominal if params.nominal is not None else params
        return day_params(base, day), day

    def seeded(self, params: Params, seeds: Sequence[int]) -> list[tuple[Params, Day]]:
        """The days of ``seeds``, each drawn with ``numpy.random.default_rng(seed)``."""
        return [self.sample(params, np.random.default_rng(int(s))) for s in seeds]

    def demand_bound(self, params: Params) -> float:
        """The largest ratio of a day's demand of an OD to its nominal peak [-]: the largest
        origin factor times the largest rescaling of a shift (at the ends of
        ``peak_shift_s``), so that observations of the demand need no clipping.

        Raises:
            ValueError: a shift at an end of the range moves an OD's whole demand out of the
                episode (every day of this variation then would).
        """
        base = params.nominal if params.nominal is not None else params
        factor = np.full(base.network.num_ods, self.max_demand_factor)
        shifts = self.peak_shift_s if self.peak_shift_s is not None else (0.0,)
        peak = base.demand_vps.max(axis=0) if base.demand_vps.size else np.zeros(0)
        ratio = 1.0
        for shift_s in shifts:
            day = _day_demand(base, factor, int(round(shift_s / base.dt_s)))
            hi = day.max(axis=0) if day.size else np.zeros(0)
            ok = peak > 0
            if ok.any():
                ratio = max(ratio, float((hi[ok] / peak[ok]).max()))
        return ratio

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        return {k: None if v is None else list(v) for k, v in asdict(self).items()}


def day_variation(value: DayVariation | Mapping[str, Any] | None) -> DayVariation | None:
    """``value`` as a :class:`DayVariation` (a mapping holds its field names; ``None`` stays
    ``None``: the nominal day).

    Raises:
        ValueError: unknown keys or invalid values.
    """
    if value is None or isinstance(value, DayVariation):
        return value
    if not isinstance(value, Mapping):
        raise ValueError(f"days must be a DayVariation or a mapping of its fields, got "
                         f"{type(value).__name__}")
    unknown = sorted(set(value) - set(DayVariation.__dataclass_fields__))
    if unknown:
        raise ValueError(f"unknown day options {unknown} (known: origin_scale, peak_shift_s)")
    return DayVariation(**value)


def _shifted(demand: np.ndarray, n: int) -> np.ndarray:
    """(T + 1, W) the table moved by n rows: zeros before the start, the last row held."""
    if n == 0:
        return demand.copy()
    rows = demand.shape[0]
    src = np.arange(rows) - n
    out = demand[np.clip(src, 0, rows - 1)]
    out[src < 0] = 0.0
    return out


def _day_demand(params: Params, od_factor: np.ndarray, n: int) -> np.ndarray:
    """(T + 1, W) the day's demand [veh/s]: the nominal table moved by n steps, each OD's
    profile scaled to ``od_factor`` times its nominal vehicles over the horizon (module doc).

    Raises:
        ValueError: the shift moves an OD's whole demand out of the episode.
    """
    T = params.horizon_steps
    nominal = params.demand_vps
    demand = _shifted(nominal, n)
    target = od_factor * nominal[:T].sum(axis=0)
    kept = demand[:T].sum(axis=0)
    lost = (target > 0) & (kept <= 0)
    if lost.any():
        raise ValueError(f"a peak shift of {n * params.dt_s:g} s moves the whole demand of "
                         f"{int(lost.sum())} OD pair(s) out of the {T * params.dt_s:g} s "
                         "episode; choose a smaller peak_shift_s")
    demand *= np.where(kept > 0, target / np.where(kept > 0, kept, 1.0), 0.0)
    return demand


def day_params(params: Params, day: Day) -> Params:
    """The day's :class:`Params`: ``params`` (the nominal day) with the day's demand and the
    arrays made from it (module doc). ``params`` must be a nominal one.

    Raises:
        ValueError: ``params`` is already a day's, the day is of another scenario, or the shift
            moves an OD's whole demand out of the episode.
    """
    if params.nominal is not None:
        raise ValueError("day_params takes the nominal Params, not another day's")
    W, T, dt = params.network.num_ods, params.horizon_steps, params.dt_s
    if day.od_factor.shape != (W,):
        raise ValueError(f"the day has {day.od_factor.shape[0]} OD factors, the scenario {W} ODs")
    demand = _day_demand(params, day.od_factor, day.shift_steps)
    share = params.class_share_per_od
    class_demand = share * (demand[:T].sum(axis=0) * dt)
    weight = class_demand + SPLIT_WEIGHT_FLOOR_VEH
    initial = params.initial_vehicles
    link_initial = _link_initial(params)
    has_class = (class_demand.sum(axis=1) > 0) | (link_initial.sum(axis=1) > 0)
    if initial.any():
        initial = initial_vehicles_by_weight(params.network, weight, link_initial)
    ratio = weight[1] / weight[0]
    ro = readonly_array
    return replace(
        params, demand_vps=ro(demand), split_weight_veh=ro(weight), has_class=ro(has_class),
        same_split_weights=bool(has_class.all() and np.allclose(ratio, ratio[0], rtol=1e-12,
                                                                 atol=0)),
        initial_vehicles=ro(initial), od_table=ro(np.concatenate([share, weight]), float),
        nominal=params,
    )


def _link_initial(params: Params) -> np.ndarray:
    """(2, L) the initial vehicles of each link and class [veh] (sum over its slots)."""
    net = params.network
    slot_link = net.cell_link[net.slot_cell]
    return np.stack([np.bincount(slot_link, weights=params.initial_vehicles[c],
                                 minlength=net.num_links) for c in range(2)])
