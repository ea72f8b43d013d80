"""SUMO's private environment for the microscopic cross-check of eq. 1 (docs/capacity.md).

SUMO (Eclipse SUMO, EPL-2.0) is never a dependency of headway. This module (standard library
only) creates, when missing, the venv ``benchmarks/sumo/.venv`` (git-ignored) holding the pinned
``eclipse-sumo`` and ``sumolib`` wheels from PyPI, and runs SUMO's command-line programs from it.

    python benchmarks/sumo/sumo_env.py          # create/check the venv, print SUMO's version
"""

from __future__ import annotations

import subprocess
import sys
import venv
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: The private environment (``.venv/`` is in the repository's .gitignore).
VENV_DIR = HERE / ".venv"
#: The SUMO release the comparison is pinned to (``pip index versions eclipse-sumo``).
SUMO_VERSION = "1.28.0"
PACKAGES = (f"eclipse-sumo=={SUMO_VERSION}", f"sumolib=={SUMO_VERSION}",
            f"sumo-data=={SUMO_VERSION}")


def venv_python(venv_dir: Path = VENV_DIR) -> Path:
    """The interpreter of the private venv (it may not exist yet)."""
    return venv_dir / "bin" / "python"


def binary(name: str, venv_dir: Path = VENV_DIR) -> Path:
    """The path of SUMO program ``name`` (``sumo``, ``netconvert``) in the venv."""
    return venv_dir / "bin" / name


def installed_version(venv_dir: Path = VENV_DIR) -> str | None:
    """The version ``sumo --version`` prints, or None when SUMO is not installed there."""
    exe = binary("sumo", venv_dir)
    if not exe.exists():
        return None
    res = subprocess.run([str(exe), "--version"], capture_output=True, text=True, check=False)
    first = res.stdout.splitlines()[0] if res.stdout else ""
    return first.split()[-1] if res.returncode == 0 and first else None


def ensure_venv(venv_dir: Path = VENV_DIR) -> Path:
    """Create the venv and install the pinned SUMO if needed; return the ``sumo`` binary.

    Raises:
        RuntimeError: when pip fails or the installed ``sumo`` is not the pinned version.
    """
    python = venv_python(venv_dir)
    if not python.exists():
        venv.EnvBuilder(with_pip=True, clear=True).create(venv_dir)
    if installed_version(venv_dir) != SUMO_VERSION:
        print(f"installing {' '.join(PACKAGES)} into {venv_dir} (about 750 MB)", file=sys.stderr)
        res = subprocess.run(
            [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
             *PACKAGES], capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise RuntimeError(f"pip install {' '.join(PACKAGES)} failed:\n{res.stderr.strip()}")
    found = installed_version(venv_dir)
    if found != SUMO_VERSION:
        raise RuntimeError(f"{binary('sumo', venv_dir)} reports version {found}, "
                           f"expected {SUMO_VERSION}")
    return binary("sumo", venv_dir)


def main() -> int:
    """Create or check the venv; print the SUMO version."""
    try:
        exe = ensure_venv()
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"SUMO {installed_version()} at {exe}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
