"""The paper's link equations, compiled: critical density (eq. 1, and its platooning variant), the triangular fundamental
diagram (eq. 3) and the latency (eq. 4) [SI units: m, s, veh], and step 2 of the kernel
(:func:`cell_flows_lanes`), which applies them to every cell of a lane block with the link
model's sending and receiving. Called from Python they run as ordinary functions."""

from __future__ import annotations

from numba import njit

from headway.core.engine import layout as lay
from headway.core.engine.ops import maximum, minimum

__all__ = ["cell_flows_lanes", "critical_density_link_vpm", "critical_density_platoon_vpm",
           "critical_density_vpm", "fundamental_flow_vps", "latency_given_flow_s",
           "link_latency_s"]

_TINY_FLOW_VPS = 1e-300  # guards d n / f at jam density, where f = 0
_TINY_VEH = 1e-12  # a cell with fewer vehicles [veh] is empty: its AV fraction is the default


@njit(cache=True, error_model="numpy")
def critical_density_vpm(
    lanes: float, av_fraction: float, av_headway_m: float, human_headway_m: float
) -> float:
    """Paper eq. 1: n_c = b / (alpha beta^a + (1 - alpha) beta^h) [veh/m] (unclamped)."""
    return lanes / (human_headway_m + av_fraction * (av_headway_m - human_headway_m))


@njit(cache=True, error_model="numpy")
def critical_density_platoon_vpm(
    lanes: float, av_fraction: float, av_headway_m: float, human_headway_m: float
) -> float:
    """The platooning variant of eq. 1 (Lazar, Coogan and Pedarsani, CDC 2017): an AV keeps
    its headway beta^a only behind another AV and the human headway beta^h behind a human, so
    with vehicles in random order (an AV's leader is an AV with probability alpha)
    n_c = b / (alpha^2 beta^a + (1 - alpha^2) beta^h) [veh/m] (unclamped). docs/capacity.md
    compares it with eq. 1 in SUMO; a link's ``capacity_model = "platoon"`` selects it."""
    a2 = av_fraction * av_fraction
    return lanes / (human_headway_m + a2 * (av_headway_m - human_headway_m))


@njit(cache=True, error_model="numpy")
def critical_density_link_vpm(
    platoon: float, lanes: float, av_fraction: float, av_headway_m: float,
    human_headway_m: float,
) -> float:
    """A link's critical density [veh/m] (unclamped) by its ``capacity_model``: paper eq. 1
    (:func:`critical_density_vpm`) when ``platoon`` is 0 ("mixed", the default), the platooning
    variant (:func:`critical_density_platoon_vpm`) when it is 1 ("platoon")."""
    if platoon != 0.0:
        return critical_density_platoon_vpm(lanes, av_fraction, av_headway_m, human_headway_m)
    return critical_density_vpm(lanes, av_fraction, av_headway_m, human_headway_m)


@njit(cache=True, error_model="numpy")
def fundamental_flow_vps(
    density_vpm: float, critical_vpm: float, jam_vpm: float, free_flow_speed_mps: float
) -> float:
    """Paper eq. 3, the triangular fundamental diagram f(n) [veh/s], written branch-free as
    min(v n, w (n_jam - n)^+) with the backward wave speed w = v n_c / (n_jam - n_c)."""
    wave_speed_mps = free_flow_speed_mps * critical_vpm / (jam_vpm - critical_vpm)
    return minimum(free_flow_speed_mps * density_vpm,
                wave_speed_mps * maximum(jam_vpm - density_vpm, 0.0))


@njit(cache=True, error_model="numpy", inline="always")
def latency_given_flow_s(
    vehicles: float, density_vpm: float, critical_vpm: float, flow_vps: float,
    free_flow_time_s: float, max_latency_s: float,
) -> float:
    """Paper eq. 4 with the flow f(n) at hand: d / v in free flow, else N / f (equal to the
    paper's d (n_jam / f + (n_c - n_jam) / (v n_c))), capped at ``max_latency_s`` [s]."""
    congested = minimum(vehicles / maximum(flow_vps, _TINY_FLOW_VPS), max_latency_s)
    return free_flow_time_s if density_vpm <= critical_vpm else congested


@njit(cache=True, error_model="numpy")
def link_latency_s(
    length_m: float, density_vpm: float, critical_vpm: float, jam_vpm: float,
    free_flow_speed_mps: float, max_latency_s: float,
) -> float:
    """Paper eq. 4 from the density: d / v in free flow, else d n / f(n), capped at
    ``max_latency_s`` because it diverges as f -> 0 at jam density [s] (the kernel's
    :func:`latency_given_flow_s` with f from :func:`fundamental_flow_vps`)."""
    flow = fundamental_flow_vps(density_vpm, critical_vpm, jam_vpm, free_flow_speed_mps)
    return latency_given_flow_s(length_m * density_vpm, density_vpm, critical_vpm, flow,
                                length_m / free_flow_speed_mps, max_latency_s)


@njit(cache=True, error_model="numpy", inline="always")
def cell_flows_lanes(cell_f, cell_link, hw, agg, cell_o, inv_veh, send, receive, dt, is_ctm, n):
    """Step 2 of the kernel for every cell ``k`` and lane ``j`` of a block, from its vehicles
    per class at the start of the step ``agg`` (2, K, lanes) [veh] and its link's AV headway
    ``hw`` [m]: AV fraction, critical density (eq. 1) clamped below jam ``cell_o[O_NC]``,
    the fundamental diagram (eq. 3), the latency (eq. 4) ``cell_o[O_LAT]`` [s], ``inv_veh`` =
    1 / vehicles (0 if empty), and the sending and receiving flows [veh per step]: the paper's
    link model ``min(f dt, N)`` and ``(n_jam - n)^+ d``; with ``is_ctm`` then the cell
    transmission model's ``min(v n, C) dt`` (at most its vehicles) and ``min(C, w (n_jam -
    n)^+) dt`` (at most the paper model's room), with capacity C = v n_c and wave speed w = C /
    (n_jam - n_c). One loop body per cell, without calls that take the arrays: inside the
    kernel each such call would count references to its arrays once per cell."""
    for k in range(cell_f.shape[1]):
        length = cell_f[lay.C_LEN, k]
        v = cell_f[lay.C_V, k]
        jam = cell_f[lay.C_JAM, k]
        lanes = cell_f[lay.C_LANES, k]
        human_h = cell_f[lay.C_HH, k]
        nc_max = cell_f[lay.C_NCMAX, k]
        alpha0 = cell_f[lay.C_ALPHA0, k]
        platoon = cell_f[lay.C_PLATOON, k]  # the link's capacity_model: 1 = "platoon"
        max_lat = cell_f[lay.C_MAXLAT, k]
        link = cell_link[k]
        free_time = length / v
        inv_length = 1.0 / length
        # One loop computes eq. 1 and 3 as calls: critical_density_link_vpm and fundamental_flow_vps
        # are compiled on their own, without the kernel's contraction of products and sums
        # into fused operations, so that every state gets the same rounding as a call from
        # Python.
        for j in range(n):
            veh = agg[0, k, j] + agg[1, k, j]
            occupied = veh > _TINY_VEH
            iv = 1.0 / veh if occupied else 0.0
            density = veh * inv_length
            alpha = agg[0, k, j] * iv if occupied else alpha0
            crit = minimum(critical_density_link_vpm(platoon, lanes, alpha, hw[link, j],
                                                     human_h), nc_max)
            flow = fundamental_flow_vps(density, crit, jam, v)
            # On every step: a branch here would keep the loop from vectorising.
            cell_o[lay.O_LAT, k, j] = latency_given_flow_s(veh, density, crit, flow, free_time,
                                                           max_lat)
            cell_o[lay.O_NC, k, j] = crit
            inv_veh[k, j] = iv
            send[k, j] = minimum(flow * dt, veh)
            receive[k, j] = maximum(jam - density, 0.0) * length
        if is_ctm:
            for j in range(n):
                veh = agg[0, k, j] + agg[1, k, j]
                density = veh * inv_length
                crit = cell_o[lay.O_NC, k, j]
                cap = v * crit
                send[k, j] = minimum(minimum(v * density, cap) * dt, veh)
                wave = cap / (jam - crit)
                receive[k, j] = minimum(
                    minimum(cap, wave * maximum(jam - density, 0.0)) * dt, receive[k, j])
