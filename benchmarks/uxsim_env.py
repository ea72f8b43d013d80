"""UXsim's private environment for the network benchmarks, and running UXsim in it.

UXsim (MIT licence) is the peer simulator headway is compared with; it is never a dependency of
headway. This module (standard library only, any Python >= 3.10) creates, when missing,
a private venv ``benchmarks/.venv-uxsim`` (git-ignored) holding ``uxsim==1.15.1`` from PyPI,
checks that UXsim's C++ mode works there, and runs ``benchmarks/uxsim_run.py`` inside it,
one process per (scenario, mode) so that each run's peak memory is its own.

    python benchmarks/uxsim_env.py                      # create/check the venv
    python benchmarks/uxsim_env.py --run siouxfalls:cpp --run siouxfalls:python
    python benchmarks/uxsim_env.py --all --nice 10      # the four runs, one JSON line each

From Python (``benchmarks/bench_networks.py``): ``ensure_venv()`` then
``run_uxsim("siouxfalls", "cpp")`` -> the dict that ``uxsim_run.py`` prints.

C++ mode (``World(..., cpp=True)``): PyPI ships UXsim 1.15.1 as binary wheels that contain the
compiled engine (``uxsim/uxsim_cpp.cpython-311-x86_64-linux-gnu.so`` for this machine's
CPython 3.11 on x86-64 Linux, manylinux_2_28), so ``pip install`` needs no compiler and no build
step here. Where no wheel fits, pip builds the source distribution, whose build backend is
scikit-build-core with nanobind: that needs CMake and a C++ compiler (gcc/g++ and cmake are
installed on this machine). ``check_cpp`` runs a one-link scenario in both modes and fails
loudly if the C++ engine is missing or disagrees with the Python engine on it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import venv
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
#: The private environment (listed in .gitignore).
VENV_DIR = HERE / ".venv-uxsim"
#: The UXsim release the comparison is pinned to.
UXSIM_VERSION = "1.15.1"
#: Scenarios and modes ``uxsim_run.py`` knows.
SCENARIOS = ("siouxfalls", "chicago-sketch")
MODES = ("cpp", "python")

# One link o -> d, 1 km at 20 m/s, 50 vehicles over 100 s, both modes: every trip completes and
# the two engines give the same counts and (to one 5 s step) the same mean trip time.
_CPP_CHECK = r"""
import json, uxsim
out = {}
for cpp in (True, False):
    W = uxsim.World(name="", deltan=5, tmax=600, print_mode=0, save_mode=0, show_mode=0,
                    random_seed=0, cpp=cpp)
    W.addNode("o", 0, 0); W.addNode("d", 1000, 0)
    W.addLink("l", "o", "d", length=1000, free_flow_speed=20)
    W.adddemand("o", "d", 0, 100, flow=0.5)
    W.exec_simulation()
    a = W.analyzer
    out["cpp" if cpp else "python"] = dict(kind=type(W).__name__, trips=float(a.trip_all),
        completed=float(a.trip_completed), mean_trip_s=float(a.average_travel_time))
print(json.dumps(out))
"""


def venv_python(venv_dir: Path = VENV_DIR) -> Path:
    """The interpreter of the private venv (it may not exist yet)."""
    return venv_dir / "bin" / "python"


def _installed_version(python: Path) -> str | None:
    probe = "from importlib.metadata import version; print(version('uxsim'))"
    res = subprocess.run([str(python), "-c", probe], capture_output=True, text=True, check=False)
    return res.stdout.strip() if res.returncode == 0 else None


def check_cpp(python: Path) -> dict[str, Any]:
    """Run the one-link check in both modes; raise RuntimeError unless C++ mode works and agrees."""
    res = subprocess.run([str(python), "-c", _CPP_CHECK], capture_output=True, text=True,
                         check=False)
    if res.returncode != 0:
        raise RuntimeError(f"UXsim C++ mode check failed:\n{res.stderr.strip()}")
    out: dict[str, Any] = json.loads(res.stdout.strip().splitlines()[-1])
    cpp, py = out["cpp"], out["python"]
    problems = []
    if cpp["kind"] != "CppWorld":
        problems.append(f"World(cpp=True) built a {cpp['kind']}, not the C++ CppWorld")
    for name, r in out.items():
        if not r["trips"] == r["completed"] == 50.0:
            problems.append(f"{name}: {r['completed']:g} of {r['trips']:g} trips completed, expected 50")
    if abs(cpp["mean_trip_s"] - py["mean_trip_s"]) > 5.0:
        problems.append(f"mean trip time C++ {cpp['mean_trip_s']:g} s vs Python {py['mean_trip_s']:g} s")
    if problems:
        raise RuntimeError("UXsim C++ mode check failed: " + "; ".join(problems))
    return out


def ensure_venv(venv_dir: Path = VENV_DIR, *, check: bool = True) -> Path:
    """Create the venv and install the pinned UXsim if needed; return its interpreter.

    Raises:
        RuntimeError: when pip fails or (with ``check``) UXsim's C++ mode does not work.
    """
    python = venv_python(venv_dir)
    if not python.exists():
        venv.EnvBuilder(with_pip=True, clear=True).create(venv_dir)
    if _installed_version(python) != UXSIM_VERSION:
        res = subprocess.run(
            [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
             f"uxsim=={UXSIM_VERSION}"],
            capture_output=True, text=True, check=False,
        )
        if res.returncode != 0 or _installed_version(python) != UXSIM_VERSION:
            raise RuntimeError(f"pip install uxsim=={UXSIM_VERSION} failed:\n{res.stderr.strip()}")
    if check:
        check_cpp(python)
    return python


def run_uxsim(
    scenario: str, mode: str, *, seed: int | None = None, data: Path | None = None,
    nice: int = 0, venv_dir: Path = VENV_DIR,
) -> dict[str, Any]:
    """Run ``uxsim_run.py SCENARIO --mode MODE`` in the venv; return its JSON object.

    Args:
        scenario: ``"siouxfalls"`` or ``"chicago-sketch"``.
        mode: ``"cpp"`` or ``"python"``.
        seed: UXsim's random seed (default: the scenario's own, see ``uxsim_run.SCENARIOS``).
        data: folder of the shared CSVs (default: ``<repo>/../shared/data/uxsim``).
        nice: run under ``nice -n NICE`` when > 0 (the machine is shared).
    """
    if scenario not in SCENARIOS or mode not in MODES:
        raise ValueError(f"unknown scenario/mode {scenario!r}/{mode!r}")
    cmd = [str(venv_python(venv_dir)), str(HERE / "uxsim_run.py"), scenario, "--mode", mode]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    if data is not None:
        cmd += ["--data", str(data)]
    return run_json(cmd, nice)


def run_json(cmd: list[str], nice: int = 0, env: dict[str, str] | None = None) -> dict[str, Any]:
    """Run ``cmd`` (under ``nice -n NICE`` if > 0) and return the JSON object on the last line
    of its stdout; RuntimeError with its stderr if it fails."""
    if nice > 0:
        cmd = ["nice", "-n", str(nice), *cmd]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr.strip()}")
    result: dict[str, Any] = json.loads(res.stdout.strip().splitlines()[-1])
    return result


def _parse_run(text: str) -> tuple[str, str]:
    scenario, _, mode = text.partition(":")
    if scenario not in SCENARIOS or mode not in MODES:
        raise argparse.ArgumentTypeError(
            f"expected SCENARIO:MODE with SCENARIO in {SCENARIOS} and MODE in {MODES}, got {text!r}"
        )
    return scenario, mode


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=_parse_run, action="append", default=[],
                        metavar="SCENARIO:MODE", help="run one scenario in one mode (repeatable)")
    parser.add_argument("--all", action="store_true", help="run both scenarios in both modes")
    parser.add_argument("--nice", type=int, default=0, help="niceness of the runs")
    parser.add_argument("--seed", type=int, default=None)
    args = parser.parse_args(argv)
    try:
        python = ensure_venv()
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        return 1
    runs = [(s, m) for s in SCENARIOS for m in MODES] if args.all else args.run
    if not runs:
        print(f"UXsim {UXSIM_VERSION} with a working C++ mode: {python}")
    for scenario, mode in runs:
        print(json.dumps(run_uxsim(scenario, mode, seed=args.seed, nice=args.nice)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
