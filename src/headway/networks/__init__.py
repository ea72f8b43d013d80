"""Importers: TNTP and GMNS network files to scenario folders (``docs/networks.md``).

Every conversion choice is an option of :class:`ImportOptions` with its default and source;
:func:`tntp_to_scenario` and :func:`gmns_to_scenario` return an :class:`ImportResult`, which
:func:`write_scenario_dir` writes as ``scenario.toml`` plus CSV tables.
"""

from headway.networks.build import (
    Adjustment,
    ImportResult,
    NetworkFileError,
    RawNetwork,
    build_scenario,
    write_scenario_dir,
)
from headway.networks.gmns_import import gmns_to_scenario
from headway.networks.options import ImportOptions
from headway.networks.tntp_import import tntp_to_scenario

__all__ = [
    "Adjustment",
    "ImportOptions",
    "ImportResult",
    "NetworkFileError",
    "RawNetwork",
    "build_scenario",
    "gmns_to_scenario",
    "tntp_to_scenario",
    "write_scenario_dir",
]
