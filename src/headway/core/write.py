"""Scenario -> TOML text in the schema of ``docs/scenarios.md`` (round-trips through
:func:`headway.core.parse.parse_scenario`)."""

from __future__ import annotations

from typing import Any

from headway.core.scenario import Scenario

__all__ = ["scenario_to_toml"]


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def scenario_to_toml(s: Scenario, header_comment: str = "") -> str:
    """TOML text of a scenario; ``header_comment`` lines become ``#`` comments at the top."""
    lines = [f"# {ln}" if ln else "#" for ln in header_comment.splitlines()]
    lines += [f"name = {_toml_value(s.name)}", f"description = {_toml_value(s.description)}", ""]
    sim, rc = s.simulation, s.route_choice
    lines += ["[simulation]"] + [
        f"{k} = {_toml_value(getattr(sim, k))}"
        for k in ("dt_s", "horizon_steps", "control_interval_steps", "link_model",
                  "max_latency_factor")
    ] + ["", "[route_choice]"] + [
        f"{k} = {_toml_value(getattr(rc, k))}" for k in ("mu_human", "mu_av", "max_paths_per_od")
    ] + [""]
    for n in s.nodes:
        lines += ["[[nodes]]", f"id = {_toml_value(n.id)}"]
        if n.x_m is not None and n.y_m is not None:
            lines += [f"x = {_toml_value(float(n.x_m))}", f"y = {_toml_value(float(n.y_m))}"]
    lines.append("")
    for lk in s.links:
        lines += [
            "[[links]]", f"id = {_toml_value(lk.id)}", f"from = {_toml_value(lk.from_node)}",
            f"to = {_toml_value(lk.to_node)}",
        ] + [
            f"{k} = {_toml_value(getattr(lk, k))}"
            for k in ("length_m", "lanes", "free_flow_speed_mps", "jam_density_vpm",
                      "human_headway_m", "av_headway_min_m", "av_headway_max_m", "controllable",
                      "cells", "initial_av", "initial_human")
        ]
    lines.append("")
    for d in s.demand:
        lines += [
            "[[demand]]", f"origin = {_toml_value(d.origin)}",
            f"destination = {_toml_value(d.destination)}", f"av_share = {_toml_value(d.av_share)}",
            f"times_s = {_toml_value(list(d.times_s))}",
            f"rates_vps = {_toml_value(list(d.rates_vps))}",
            "paths = " + ('"auto"' if d.paths is None else _toml_value([list(p) for p in d.paths])),
        ]
    return "\n".join(lines) + "\n"
