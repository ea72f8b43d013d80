"""The run viewer: run folders (``headway simulate --out``) drawn as one self-contained HTML page.

``read_run_folder`` reads a run, ``write_viewer`` writes the page for one run or two runs of the
same network side by side (``docs/viewer.md``). numpy and the standard library only; networkx
only for a network without node coordinates, pyarrow only for ``links.parquet``.
"""

from . import run_folder
from .build import ViewerOptions, ViewerPage, build_viewer, write_viewer
from .run_folder import *  # noqa: F403  (the run-folder API is the viewer's too)

__all__ = ["ViewerOptions", "ViewerPage", "build_viewer", "write_viewer"]
__all__ += run_folder.__all__
