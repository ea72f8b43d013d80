"""The paper's link equations, compiled: critical density (eq. 1, and its platooning variant),
the triangular fundamental diagram (eq. 3) and the latency (eq. 4) [SI units: m, s, veh]. The
kernel calls them per cell and lane; called from Python they run as ordinary functions."""

from __future__ import annotations

from numba import njit

from headway.core.ops import maximum, minimum

__all__ = ["critical_density_link_vpm", "critical_density_platoon_vpm", "critical_density_vpm",
           "fundamental_flow_vps", "latency_given_flow_s", "link_latency_s"]

_TINY_FLOW_VPS = 1e-300  # guards d n / f at jam density, where f = 0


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
