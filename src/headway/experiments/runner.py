"""Run many independent jobs in parallel processes (or on Ray), resumably.

Each job is a :class:`RunSpec`, a small frozen description with a stable ``run_id``. Its result
is a JSON-serialisable dict written atomically to ``DIR/runs/<run_id>.json`` as soon as it
finishes; a job whose file exists is skipped, so an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Literal

from headway.core.files import FolderInUseError, atomic_write_json, check_out_folder

Backend = Literal["local", "ray"]


@dataclass(frozen=True)
class RunSpec:
    """One job of a sweep.

    Attributes:
        kind: what to run, e.g. ``"train"`` (the executor decides what each kind means).
        scenario: built-in scenario name or path.
        seed: random seed (training, optimiser).
        mu: if set, mu^a = mu^h = mu [1/s] overrides the scenario's rationality.
        av_share: if set, the AV share of all demand and initial vehicles [0-1].
        settings: extra keyword settings as sorted (key, value) pairs (hashable).
    """

    kind: str
    scenario: str
    seed: int = 0
    mu: float | None = None
    av_share: float | None = None
    settings: tuple[tuple[str, Any], ...] = field(default_factory=tuple)

    @property
    def run_id(self) -> str:
        """Stable, file-name-safe identifier."""
        parts = [self.kind, Path(self.scenario).stem]
        if self.mu is not None:
            parts.append(f"mu{self.mu:g}")
        if self.av_share is not None:
            parts.append(f"alpha{self.av_share:g}")
        parts.append(f"seed{self.seed}")
        parts += [f"{k}{v}" for k, v in self.settings]
        return "-".join(str(p).replace("/", "_").replace(" ", "") for p in parts)

    def setting(self, key: str, default: Any = None) -> Any:
        return dict(self.settings).get(key, default)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["settings"] = dict(self.settings)
        d["run_id"] = self.run_id
        return d


Executor = Callable[[RunSpec, str], dict[str, Any]]


def default_jobs() -> int:
    """Worker processes: one per core."""
    return max(1, os.cpu_count() or 1)


def prepare_reproduction_folder(out: Path, force: bool) -> None:
    """The resume policy of ``headway reproduce``: ``out`` must be new, empty or a
    reproduction's (``runs/`` or ``results.json``: its finished runs are reused); ``force``
    deletes it first.

    Raises:
        FolderInUseError: ``out`` holds other files (and ``force`` is off).
    """
    try:
        check_out_folder(out, force)
    except FolderInUseError:
        if not ((out / "runs").is_dir() or (out / "results.json").is_file()):
            raise
    if force and out.is_dir():
        shutil.rmtree(out)


def result_path(out_dir: Path, spec: RunSpec) -> Path:
    return out_dir / "runs" / f"{spec.run_id}.json"


def load_result(out_dir: Path, spec: RunSpec) -> dict[str, Any] | None:
    """The finished result of ``spec``, or None."""
    path = result_path(out_dir, spec)
    if not path.exists():
        return None
    return json.loads(path.read_text(encoding="utf-8"))


def _run_one(
    executor: Executor, spec: RunSpec, out_dir: str, write: bool = True
) -> dict[str, Any]:
    """Worker entry: run, time, and write the result atomically (a local worker writes, so a
    result survives even if the parent is interrupted right after)."""
    # One thread per worker: parallelism comes from the processes.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    t0 = time.perf_counter()
    result = executor(spec, out_dir)
    result = {"spec": spec.as_dict(), "wall_s": time.perf_counter() - t0, **result}
    if write:
        atomic_write_json(result_path(Path(out_dir), spec), result)
    return result


def run_all(
    specs: Sequence[RunSpec], executor: Executor, out_dir: Path, jobs: int = 1,
    backend: Backend = "local", address: str | None = None,
    progress: Callable[[int, int, RunSpec | None, float], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """Run every spec not finished yet; return all results by run id.

    Args:
        executor: a module-level function ``(spec, out_dir) -> dict`` (it must be picklable).
        jobs: parallel worker processes (local) or concurrent tasks (ray).
        backend: ``"local"`` process pool, or ``"ray"`` (needs ``pip install headway[ray]``).
        address: Ray cluster address (``None`` starts a local Ray instance).
        progress: called as ``progress(done, total, finished_spec, elapsed_s)``.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    unique = list({s.run_id: s for s in specs}.values())
    results: dict[str, dict[str, Any]] = {}
    todo = []
    for s in unique:
        done = load_result(out_dir, s)
        if done is not None:
            results[s.run_id] = done
        else:
            todo.append(s)
    t0 = time.perf_counter()
    total = len(unique)
    if progress:
        progress(len(results), total, None, 0.0)
    if not todo:
        return results
    if backend == "ray":
        return _run_ray(todo, executor, out_dir, jobs, address, results, total, progress, t0)
    if backend != "local":
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if jobs == 1:
        for s in todo:
            results[s.run_id] = _run_one(executor, s, str(out_dir))
            if progress:
                progress(len(results), total, s, time.perf_counter() - t0)
        return results
    # 'spawn' keeps workers free of the parent's threads (numba, torch) and their locks.
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        pending: dict[Future[dict[str, Any]], RunSpec] = {
            pool.submit(_run_one, executor, s, str(out_dir)): s for s in todo
        }
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    s = pending.pop(fut)
                    results[s.run_id] = fut.result()
                    if progress:
                        progress(len(results), total, s, time.perf_counter() - t0)
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise
    return results


def _run_ray(
    todo: list[RunSpec], executor: Executor, out_dir: Path, jobs: int, address: str | None,
    results: dict[str, dict[str, Any]], total: int,
    progress: Callable[[int, int, RunSpec | None, float], None] | None, t0: float,
) -> dict[str, dict[str, Any]]:
    try:
        import ray
    except ImportError:
        raise RuntimeError("the ray backend needs Ray: pip install 'headway[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(
            address=address, num_cpus=None if address else jobs, include_dashboard=False,
            log_to_driver=False, ignore_reinit_error=True,
        )
    remote = ray.remote(num_cpus=1)(_run_one)
    try:
        # Ray workers may sit on other machines: they return results and the driver writes
        # them; files a job writes itself (models) need DIR on a shared file system.
        refs = {remote.remote(executor, s, str(out_dir), False): s for s in todo}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                s = refs.pop(ref)
                results[s.run_id] = ray.get(ref)
                atomic_write_json(result_path(out_dir, s), results[s.run_id])
                if progress:
                    progress(len(results), total, s, time.perf_counter() - t0)
    finally:
        if started_here:
            ray.shutdown()
    return results
