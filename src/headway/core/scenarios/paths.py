"""Path sets: the routes drivers of each OD pair choose among (paper eqs. 5-7).

:func:`scenario_paths` runs once per scenario, when the
:class:`headway.core.scenarios.scenario.Scenario` is built and validated; the scenario keeps the
result (``Scenario.paths``) for the network. Explicit ``paths`` of a demand entry are used as given;
``paths = "auto"`` takes the ``route_choice.max_paths_per_od`` shortest loopless paths by free-flow
time (:func:`k_shortest_paths`; all of them when there are fewer, which on small networks is every
simple path). Zone nodes (``through = false``) start or end paths but are never passed through.

:func:`k_shortest_paths` finds, for many OD pairs at once, the ``k`` loopless paths of least
cost, exactly: paths are ranked by cost and then by their sequence of link indices
(lexicographically), so the result is deterministic even with ties; an OD pair with fewer than
``k`` loopless paths gets all of them, one without a path (or with origin = destination) gets
none. Costs are ranked in exact integer arithmetic (:func:`integer_costs`): each link cost is
rounded to a multiple of ``2**-60`` times the network's total link cost (5e-13 s on
Chicago-Sketch), so a path's rank does not depend on the order of a float sum, and paths with
equal link costs tie exactly and are then ordered by link indices. Only paths whose costs
differ by less than that resolution can rank differently than by float sums. Reported costs
are float sums of the link costs, left to right. The search (Yen's deviations with Lawler's
rule and the Martins-Pascoal-Santos shortcut on one reverse shortest-path tree per destination)
is compiled, in :mod:`headway.core.scenarios.paths_kernels`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from headway.core.scenarios.paths_kernels import solve
from headway.core.scenarios.spec import ScenarioFields

__all__ = ["PathTable", "integer_costs", "k_shortest_paths", "scenario_paths"]

IntArray = np.ndarray
FloatArray = np.ndarray

_COST_BITS = 60
"""The network's total link cost is scaled to at most ``2**_COST_BITS`` integer units, so a sum
of two path costs cannot overflow int64."""


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class PathTable:
    """Paths of many OD pairs, as CSR arrays of link indices. Arrays are read-only.

    Attributes:
        od: OD index of each path, shape (P,); the paths of an OD pair are contiguous, OD pairs
            in increasing order, each OD's paths by (cost, link sequence).
        offsets: path ``p`` is ``links[offsets[p]:offsets[p + 1]]``, shape (P + 1,).
        links: link indices of all paths, concatenated.
        cost_s: path cost [s] (sum of the link costs, i.e. free-flow time), shape (P,).
        num_ods: number of OD pairs asked for (some may have no path).
    """

    od: IntArray
    offsets: IntArray
    links: IntArray
    cost_s: FloatArray
    num_ods: int

    def __post_init__(self) -> None:
        p = self.od.shape[0]
        if self.offsets.shape != (p + 1,) or self.cost_s.shape != (p,):
            raise ValueError("PathTable: od, offsets and cost_s disagree on the number of paths")
        if int(self.offsets[-1]) != self.links.shape[0]:
            raise ValueError("PathTable: offsets[-1] must equal the number of links")

    def __eq__(self, other: object) -> bool:
        """Equal path sets: the same paths of the same OD pairs in the same order."""
        if not isinstance(other, PathTable):
            return NotImplemented
        return self.num_ods == other.num_ods and all(
            np.array_equal(getattr(self, f), getattr(other, f))
            for f in ("od", "offsets", "links", "cost_s")
        )

    __hash__ = None  # type: ignore[assignment]  # arrays: not hashable

    @property
    def num_paths(self) -> int:
        """Number of paths P."""
        return int(self.od.shape[0])

    @property
    def od_offsets(self) -> IntArray:
        """Paths of OD ``w`` are ``od_offsets[w]:od_offsets[w + 1]``, shape (num_ods + 1,)."""
        return np.searchsorted(self.od, np.arange(self.num_ods + 1), side="left")

    def path(self, p: int) -> IntArray:
        """Link indices of path ``p``."""
        return self.links[self.offsets[p] : self.offsets[p + 1]]

    def od_paths(self, w: int) -> range:
        """Indices of the paths of OD ``w``."""
        starts = self.od_offsets
        return range(int(starts[w]), int(starts[w + 1]))


# --------------------------------------------------------------------------- public entry point


def _index_array(name: str, a: ArrayLike, upper: int) -> IntArray:
    out = np.ascontiguousarray(a, dtype=np.int64)
    if out.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {out.shape}")
    if out.size and (out.min() < 0 or out.max() >= upper):
        raise ValueError(f"{name} must hold indices in 0..{upper - 1}")
    return out


def _csr(keys: IntArray, num_nodes: int) -> tuple[IntArray, IntArray]:
    """Links grouped by ``keys`` (a node per link), each group in link order."""
    order = np.argsort(keys, kind="stable").astype(np.int64)
    start = np.zeros(num_nodes + 1, np.int64)
    np.cumsum(np.bincount(keys, minlength=num_nodes), out=start[1:])
    return start, order


def integer_costs(link_cost_s: ArrayLike) -> IntArray:
    """Link costs [s] as integers for exact ranking: ``round(cost * 2**e)``, with ``e`` the
    largest exponent that keeps the total within ``2**60`` before rounding (so a sum of two
    path costs fits in int64). Paths tie exactly when their rounded costs do."""
    cost = np.asarray(link_cost_s, dtype=np.float64)
    total = float(cost.sum())
    if total == 0.0:
        return np.zeros(cost.shape, np.int64)
    shift = _COST_BITS - math.ceil(math.log2(total))
    return np.rint(np.ldexp(cost, shift)).astype(np.int64)


def k_shortest_paths(
    num_nodes: int,
    link_from: ArrayLike,
    link_to: ArrayLike,
    link_cost_s: ArrayLike,
    od_origin: ArrayLike,
    od_destination: ArrayLike,
    k: int,
    no_through: ArrayLike | None = None,
) -> PathTable:
    """The ``k`` shortest loopless paths of every OD pair (the path sets of paper eqs. 5-7).

    Args:
        num_nodes: number of nodes N; nodes are ``0..N-1``.
        link_from, link_to: tail and head node of each link, shape (L,). Parallel links are
            distinct paths; self-loops are never on a loopless path.
        link_cost_s: link cost [s] (free-flow time), finite and >= 0, shape (L,).
        od_origin, od_destination: nodes of each OD pair, shape (W,).
        k: paths per OD pair, >= 1.
        no_through: bool per node, shape (N,), or None (all False). Such nodes (zones,
            centroids) may start or end a path but never lie inside one.

    Returns:
        A :class:`PathTable`: per OD pair its ``min(k, number of loopless paths)`` least-cost
        paths, ordered by cost (ranked exactly, see the module notes) and then by link
        indices; none when origin = destination or the destination cannot be reached.

    Raises:
        ValueError: bad shapes, out-of-range indices, negative or non-finite costs, ``k < 1``.
    """
    if num_nodes < 0:
        raise ValueError(f"num_nodes must be >= 0, got {num_nodes}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    lfrom = _index_array("link_from", link_from, num_nodes)
    lto = _index_array("link_to", link_to, num_nodes)
    cost = np.ascontiguousarray(link_cost_s, dtype=np.float64)
    if lto.shape != lfrom.shape or cost.shape != lfrom.shape:
        raise ValueError("link_from, link_to and link_cost_s must have the same shape")
    if not np.all(np.isfinite(cost)) or np.any(cost < 0):
        raise ValueError("link_cost_s must be finite and >= 0")
    origin = _index_array("od_origin", od_origin, num_nodes)
    dest = _index_array("od_destination", od_destination, num_nodes)
    if origin.shape != dest.shape:
        raise ValueError("od_origin and od_destination must have the same shape")
    if no_through is None:
        blocked = np.zeros(num_nodes, np.bool_)
    else:
        blocked = np.ascontiguousarray(no_through)
        if blocked.dtype != np.bool_ or blocked.shape != (num_nodes,):
            raise ValueError(f"no_through must be a bool array of shape ({num_nodes},)")
    out_start, out_link = _csr(lfrom, num_nodes)
    in_start, in_link = _csr(lto, num_nodes)
    net = (lfrom, lto, integer_costs(cost), out_start, out_link, blocked, in_start, in_link)
    od_order = np.argsort(dest, kind="stable").astype(np.int64)
    p_od, p_len, p_cost, p_links = solve(net, cost, origin, dest, od_order, np.int64(k))
    # Back to OD order (stable: each OD's paths keep their rank).
    order = np.argsort(p_od, kind="stable")
    starts = np.concatenate(([0], np.cumsum(p_len)))[:-1]
    lengths = p_len[order]
    offsets = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)
    gather = np.repeat(starts[order] - offsets[:-1], lengths) + np.arange(offsets[-1])
    return PathTable(
        od=_readonly(p_od[order]),
        offsets=_readonly(offsets),
        links=_readonly(p_links[gather.astype(np.int64)]),
        cost_s=_readonly(p_cost[order]),
        num_ods=int(origin.shape[0]),
    )


def scenario_paths(s: ScenarioFields) -> PathTable:
    """The path set of every OD pair of ``s`` (module doc), in demand order; an OD pair without
    a path has none (validation reports it). Explicit paths must name known links (the parser
    checks); their connectivity is checked by validation."""
    link_pos = {lk.id: i for i, lk in enumerate(s.links)}
    node_pos = {n.id: i for i, n in enumerate(s.nodes)}
    auto = [w for w, d in enumerate(s.demand) if d.paths is None]
    fft = np.array([lk.length_m / lk.free_flow_speed_mps for lk in s.links], dtype=float)
    found = k_shortest_paths(
        len(s.nodes),
        [node_pos[lk.from_node] for lk in s.links],
        [node_pos[lk.to_node] for lk in s.links],
        fft,
        [node_pos[s.demand[w].origin] for w in auto],
        [node_pos[s.demand[w].destination] for w in auto],
        s.route_choice.max_paths_per_od,
        np.array([not n.through for n in s.nodes], dtype=bool),
    ) if auto else None
    if found is not None and len(auto) == len(s.demand):
        return found
    # Some OD pairs give explicit paths: splice them in, in demand order.
    paths: list[np.ndarray] = []
    od: list[int] = []
    auto_rank = {w: j for j, w in enumerate(auto)}
    starts = found.od_offsets if found is not None else None
    for w, d in enumerate(s.demand):
        if d.paths is not None:
            given = [np.array([link_pos[x] for x in p], dtype=np.int64) for p in d.paths]
        else:
            assert found is not None and starts is not None
            j = auto_rank[w]
            given = [found.path(p) for p in range(int(starts[j]), int(starts[j + 1]))]
        paths += given
        od += [w] * len(given)
    lengths = np.array([len(p) for p in paths], dtype=np.int64)
    links = np.concatenate(paths) if paths else np.zeros(0, np.int64)
    cost = np.array([float(fft[p].sum()) for p in paths])
    return PathTable(
        od=_readonly(np.array(od, dtype=np.int64)),
        offsets=_readonly(np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)),
        links=_readonly(links.astype(np.int64)),
        cost_s=_readonly(cost),
        num_ods=len(s.demand),
    )
