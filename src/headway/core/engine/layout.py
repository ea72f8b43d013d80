"""The array layout of the compiled kernel (:mod:`headway.core.engine.kernel`): the rows of its
packed parameter and output tables, the order of its packed index arrays, and the width of its lane
blocks (docs/benchmarks.md)."""

from __future__ import annotations

from collections import namedtuple

__all__ = [
    "BLOCK_BYTES", "INDEX_NAMES", "LANES", "KernelIndex", "MIN_LANES", "block_lanes", "work_size",
]

# Rows of the packed per-cell parameter table.
C_LEN, C_V, C_JAM, C_LANES, C_HH, C_NCMAX, C_MAXLAT, C_ALPHA0, C_INVLINK, C_PLATOON = range(10)
C_ROWS = 10
# Rows of the per-link table.
L_HMIN, L_HMAX, L_HH, L_INVLEN = range(4)
L_ROWS = 4
# The kernel's packed float constants: dt [s], mu (AV, human) [1/s], then the per-OD,
# per-cell and per-link tables, each flattened row by row.
F_DT, F_MU = 0, 1
F_HEADER = 3
# The kernel's packed integer constants (flags 0/1), then the index arrays' offsets and the
# index arrays themselves (INDEX_NAMES).
(P_CTM, P_HORIZON, P_UPDATE, P_HAS_CLASS, _P_HAS_HUMAN, P_SAME_WEIGHTS, P_K, P_L, P_W, P_R,
 P_MAX_IN, P_MAX_OUT, P_MAX_T) = range(13)
P_HEADER = 13
# Rows of the per-OD table: class shares (AV, human), then split weights ω (AV, human) [veh].
# Rows of the per-step per-cell output table.
O_AV, O_HU, O_RHO, O_NC, O_FLOW, O_LAT = range(6)
# Columns of the per-step metrics table.
M_TTT, M_DSUM, M_IN, M_OUT, M_NET, M_QUEUE = range(6)
# Rows of the per-step per-link output table: AV and human vehicles at the end, stuck time; with
# one cell per link the stuck time alone (the vehicles are the cells' O_AV and O_HU rows).
K_AV, K_HU, K_STUCK = range(3)
# The packed index arrays (``Params.index_flat``), in this order: the kernel reads them as the
# fields of a KernelIndex, each named as the Network attribute it is built from (or, for the
# few the Params add, in ``params._pack_indices``).
KernelIndex = namedtuple("KernelIndex", [
    "cell_link", "cell_slot_start", "link_first_cell", "link_ld_start", "link_controllable",
    "ld_dest", "ld_exits", "ld_te_start", "te_turn", "te_src_slot", "te_dst_slot",
    "entry_od", "entry_slot", "entry_dest", "oleg_link", "oleg_entry_start",
    "node_leg_start", "node_legs", "node_out_start", "node_out_cell", "node_turn_start",
    "node_merges",
    "turn_leg", "turn_in_local", "turn_out_local", "path_od", "path_entry", "path_link_start",
    "path_links", "path_split_te_start", "path_split_te", "split_ld", "te_unsplit",
    "od_path_start",
])
INDEX_NAMES: tuple[str, ...] = KernelIndex._fields
N_INDEX = len(INDEX_NAMES)

# States per lane block (SIMD width of the inner loops); blocks of large networks are
# narrower so that a block's work arrays stay near BLOCK_BYTES (docs/benchmarks.md), but not
# narrower than MIN_LANES: on Sioux Falls at B = 64 (about 0.5 MB of work arrays per state),
# 32 lanes ran faster than 16 or 64 (runs of benchmarks/bench_core_next.py's episodes with the
# width overridden; the L3 cache holds such blocks).
LANES = 256
MIN_LANES = 32
BLOCK_BYTES = 2 * 1024 * 1024


def block_lanes(M: int, E: int, P: int, TE: int, K: int, L: int, n_olegs: int, T: int, W: int,
                R: int, max_in: int, max_out: int, max_t: int) -> int:
    """The widest lane block for a network of these sizes: LANES, or fewer (at least
    MIN_LANES) so that a block's work arrays stay near BLOCK_BYTES."""
    rows = (4 * M + 6 * E + 8 * P + 2 * TE + 13 * K + 4 * (L + n_olegs) + T + 6 * L + 4 * W + 4 * R
            + 6 * max_in + 4 * max_out + 2 * max_t + 16)
    return min(LANES, max(MIN_LANES, BLOCK_BYTES // (8 * rows)))


#: The kernel's work arrays (blocks cut from its workspace, ``phases.work_arrays``), and the
#: elements left after each (one cache line): blocks whose sizes are multiples of a large power of
#: two would otherwise all start at the same offset modulo the page size, and their rows, read and
#: written together, would compete for the same cache sets.
WORK_BLOCKS = 37
CARVE_PAD = 8


def work_size(lanes: int, M: int, E: int, P: int, TE: int, K: int, L: int, n_olegs: int, T: int,
              W: int, R: int, max_in: int, max_out: int, max_t: int) -> int:
    """Elements of the kernel's flat workspace for lane blocks of ``lanes`` states: the rows of
    the work arrays it cuts from it (in :func:`headway.core.engine.kernel.simulate_kernel`), times
    ``lanes``."""
    Lg = L + n_olegs
    rows = (4 * M + 4 * E + 11 * P + max(P, W) + 2 * TE + 12 * K + 4 * Lg + 4 * L + T + 4 * W
            + 4 * R + max_t + (2 * max_in + 3 * max_out + max_t + 2) + 16)
    return rows * lanes + WORK_BLOCKS * CARVE_PAD
