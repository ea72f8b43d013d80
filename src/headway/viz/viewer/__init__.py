"""The run viewer: run folders (``headway simulate --out``) drawn as one self-contained HTML page.

``read_run_folder`` reads a run, ``write_viewer`` writes the page for one run or two runs of the
same network side by side (``docs/viewer.md``). numpy and the standard library only; networkx
only for a network without node coordinates, pyarrow only for ``links.parquet``.
"""

from .build import ViewerOptions, ViewerPage, build_viewer, write_viewer
from .run_folder import (
    CSV_MAX_ROWS,
    LINK_COLUMNS,
    NETWORK_COLUMNS,
    LinkSeries,
    NetworkSeries,
    RunFolder,
    RunFolderError,
    check_same_network,
    links_format_for,
    read_run_folder,
    write_run_folder,
)

__all__ = [
    "CSV_MAX_ROWS",
    "LINK_COLUMNS",
    "NETWORK_COLUMNS",
    "LinkSeries",
    "NetworkSeries",
    "RunFolder",
    "RunFolderError",
    "ViewerOptions",
    "ViewerPage",
    "build_viewer",
    "check_same_network",
    "links_format_for",
    "read_run_folder",
    "write_run_folder",
    "write_viewer",
]
