"""The compiled, immutable network: links, cells, paths and the path-slot index arrays.

State layout ("path slots", docs/model.md): every path is a contiguous run of slots, one per cell
it crosses. Vehicles keep the path they entered on, so moving forward is a shift along the run,
and cell totals are a sum over the slots that sit in the cell. All index arrays are built once
here; the dynamics only gathers and sums with them (through :mod:`headway.core.ops`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headway.core.scenario import Scenario

__all__ = ["Network", "readonly_array"]

IntArray = np.ndarray
FloatArray = np.ndarray


def readonly_array(a: np.ndarray, dtype: type | None = None) -> np.ndarray:
    """A contiguous, read-only copy or view of ``a`` (compiled tables must not change)."""
    a = np.ascontiguousarray(a, dtype=dtype)
    a.setflags(write=False)
    return a


#: LinkSpec numbers the network holds as ``link_<name>`` arrays.
_LINK_NUMBERS = ("lanes", "free_flow_speed_mps", "jam_density_vpm", "human_headway_m",
                 "av_headway_min_m", "av_headway_max_m")


@dataclass(frozen=True, eq=False)
class Network:
    """Index arrays of a scenario's network. Build with :meth:`from_scenario`.

    Shapes: L links, K cells, P paths, W OD pairs, S path slots. Arrays are read-only.
    """

    link_ids: tuple[str, ...]
    node_ids: tuple[str, ...]
    od_names: tuple[str, ...]
    paths: tuple[tuple[int, ...], ...]
    """Each path as a tuple of link indices."""
    # links
    link_length_m: FloatArray
    link_lanes: FloatArray
    link_free_flow_speed_mps: FloatArray
    link_jam_density_vpm: FloatArray
    link_human_headway_m: FloatArray
    link_av_headway_min_m: FloatArray
    link_av_headway_max_m: FloatArray
    link_controllable: np.ndarray
    link_cells: IntArray
    link_from: IntArray
    link_to: IntArray
    # cells
    cell_link: IntArray
    cell_length_m: FloatArray
    cell_index_in_link: IntArray
    # paths and ODs
    path_od: IntArray
    od_path_start: IntArray
    """First path index of each OD (paths of an OD are contiguous)."""
    od_av_share: FloatArray
    # slots
    slot_path: IntArray
    slot_cell: IntArray
    slot_link: IntArray
    slot_src: IntArray
    """Where a slot's inflow comes from: index into ``concat(slot_outflow, queue_outflow)``."""
    slot_next_cell: IntArray
    """Cell a slot's outflow enters; ``K`` (the sink) at a path's end."""
    path_first_slot: IntArray
    path_last_slot: IntArray
    path_first_cell: IntArray
    cell_default_av_share: FloatArray
    """AV share assumed on an empty cell: demand-weighted share of the ODs whose paths use it."""
    num_links: int
    num_cells: int
    num_paths: int
    num_ods: int
    num_slots: int

    def path_names(self) -> list[str]:
        """Readable path labels, e.g. ``"0-4-3"`` (link ids joined by dashes)."""
        return ["-".join(self.link_ids[i] for i in p) for p in self.paths]

    @classmethod
    def from_scenario(cls, s: Scenario) -> Network:
        """Compile the index arrays of a scenario (its path sets were enumerated when it was
        validated)."""
        nidx = {n.id: i for i, n in enumerate(s.nodes)}
        L = len(s.links)
        link_cells = np.array([lk.cells for lk in s.links], dtype=np.int64)
        first_cell = np.concatenate([[0], np.cumsum(link_cells)[:-1]]).astype(np.int64)
        K = int(link_cells.sum())
        cell_link = np.repeat(np.arange(L), link_cells)
        cell_index_in_link = np.arange(K) - first_cell[cell_link]
        length = np.array([lk.length_m for lk in s.links], dtype=float)
        cell_length = length[cell_link] / link_cells[cell_link]

        paths: list[tuple[int, ...]] = []
        path_od: list[int] = []
        od_start: list[int] = []
        od_names: list[str] = []
        for w, d in enumerate(s.demand):
            od_start.append(len(paths))
            od_names.append(f"{d.origin}->{d.destination}")
            for p in s.paths.od_paths(w):
                paths.append(tuple(int(x) for x in s.paths.path(p)))
                path_od.append(w)

        slots = _slots(paths, link_cells, first_cell, K)
        slot_path_a, slot_cell_a = slots["slot_path"], slots["slot_cell"]
        S = int(slot_path_a.shape[0])
        path_od_a = np.array(path_od, dtype=np.int64)

        # Empty-cell AV share: demand-weighted over the ODs using the cell.
        od_share = np.array([d.av_share for d in s.demand], dtype=float)
        od_weight = np.array(
            [max(sum(d.rates_vps), 1e-12) for d in s.demand], dtype=float
        )
        # A simple path crosses a cell at most once: one slot per (cell, path) pair.
        slot_od = path_od_a[slot_path_a]
        num = np.zeros(K)
        den = np.zeros(K)
        np.add.at(num, slot_cell_a, od_weight[slot_od] * od_share[slot_od])
        np.add.at(den, slot_cell_a, od_weight[slot_od])
        fallback = float(np.average(od_share, weights=od_weight))
        default_share = np.where(den > 0, num / np.maximum(den, 1e-300), fallback)

        ro = readonly_array
        return cls(
            link_ids=tuple(lk.id for lk in s.links),
            node_ids=tuple(n.id for n in s.nodes),
            od_names=tuple(od_names),
            paths=tuple(paths),
            link_length_m=ro(length),
            **{f"link_{name}": ro(np.array([getattr(lk, name) for lk in s.links], dtype=float))
               for name in _LINK_NUMBERS},
            link_controllable=ro(np.array([lk.controllable for lk in s.links], dtype=bool)),
            link_cells=ro(link_cells),
            link_from=ro(np.array([nidx[lk.from_node] for lk in s.links], dtype=np.int64)),
            link_to=ro(np.array([nidx[lk.to_node] for lk in s.links], dtype=np.int64)),
            cell_link=ro(cell_link),
            cell_length_m=ro(cell_length),
            cell_index_in_link=ro(cell_index_in_link),
            path_od=ro(path_od_a),
            od_path_start=ro(np.array(od_start, dtype=np.int64)),
            od_av_share=ro(od_share),
            slot_link=ro(cell_link[slot_cell_a]),
            **{name: ro(a) for name, a in slots.items()},
            cell_default_av_share=ro(default_share),
            num_links=L, num_cells=K, num_paths=len(paths), num_ods=len(od_names), num_slots=S,
        )


def _slots(paths: list[tuple[int, ...]], link_cells: np.ndarray, first_cell: np.ndarray,
           num_cells: int) -> dict[str, np.ndarray]:
    """The path-slot index arrays (module doc): every path a contiguous run of slots, one per
    cell it crosses; where each slot's inflow comes from and where its outflow goes."""
    slot_path: list[int] = []
    slot_cell: list[int] = []
    first: list[int] = []
    last: list[int] = []
    for pi, links in enumerate(paths):
        first.append(len(slot_path))
        for li in links:
            for c in range(int(link_cells[li])):
                slot_path.append(pi)
                slot_cell.append(int(first_cell[li]) + c)
        last.append(len(slot_path) - 1)
    S = len(slot_path)
    path_a = np.array(slot_path, dtype=np.int64)
    cell_a = np.array(slot_cell, dtype=np.int64)
    first_a = np.array(first, dtype=np.int64)
    last_a = np.array(last, dtype=np.int64)
    is_first = np.zeros(S, dtype=bool)
    is_first[first_a] = True
    is_last = np.zeros(S, dtype=bool)
    is_last[last_a] = True
    return {
        "slot_path": path_a, "slot_cell": cell_a,
        "slot_src": np.where(is_first, S + path_a, np.arange(S) - 1),
        "slot_next_cell": np.where(is_last, num_cells, np.roll(cell_a, -1)),
        "path_first_slot": first_a, "path_last_slot": last_a,
        "path_first_cell": np.array([int(first_cell[p[0]]) for p in paths], dtype=np.int64),
    }
