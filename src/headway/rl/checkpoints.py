"""Checkpoints of a training run, for an exact resume (docs/control.md).

A checkpoint ``DIR/checkpoints/step-<N>/`` holds ``model.zip`` (model and optimiser),
``train_state.pkl`` (a snapshot: the learner's counters and buffers, the batched environment
state and its generators, the Python, NumPy and torch generator states, the normalisation
statistics and the run's bookkeeping) and, for off-policy algorithms, ``replay_buffer.pkl``.
Each file is written atomically, and ``DIR/checkpoints/latest.json`` is written last, so it
always names a complete checkpoint. Snapshots are taken at rollout boundaries: an interrupted
and resumed run reproduces the uninterrupted one.
"""

from __future__ import annotations

import copy
import io
import json
import pickle
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from headway.core.files import atomic_write_bytes, atomic_write_json

__all__ = ["read_latest", "restore_learner", "snapshot_learner", "write_checkpoint"]

_LEARNER_FIELDS = ("num_timesteps", "_episode_num", "_current_progress_remaining", "_last_obs",
                   "_last_episode_starts", "ep_info_buffer", "ep_success_buffer")


def snapshot_learner(model: Any, venv: Any, monitor: Any, vecnorm: Any | None) -> dict[str, Any]:
    """A picklable copy of everything that evolves during learning (module doc)."""
    import torch

    m = model
    snap: dict[str, Any] = {k: copy.deepcopy(getattr(m, k)) for k in _LEARNER_FIELDS}
    snap.update({
        "num_timesteps": int(m.num_timesteps),
        "_n_updates": getattr(m, "_n_updates", 0),
        "_last_original_obs": copy.deepcopy(getattr(m, "_last_original_obs", None)),
        "rng_python": random.getstate(),
        "rng_numpy": np.random.get_state(),
        "rng_torch": torch.get_rng_state(),
        "rng_action_space": copy.deepcopy(m.action_space.np_random.bit_generator.state),
        "env": venv.get_snapshot(),
        "monitor": {
            "episode_returns": monitor.episode_returns.copy(),
            "episode_lengths": monitor.episode_lengths.copy(),
            "episode_count": monitor.episode_count,
        },
        "vecnorm": None,
    })
    if vecnorm is not None:
        v = vecnorm
        snap["vecnorm"] = {
            "obs_rms": copy.deepcopy(getattr(v, "obs_rms", None)),
            "ret_rms": copy.deepcopy(getattr(v, "ret_rms", None)),
            "returns": v.returns.copy(), "old_obs": copy.deepcopy(v.old_obs),
            "old_reward": copy.deepcopy(v.old_reward),
        }
    return snap


def restore_learner(snap: dict[str, Any], model: Any, venv: Any, monitor: Any,
                    vecnorm: Any | None) -> None:
    """Put a :func:`snapshot_learner` result back into the learner and its environments."""
    import torch

    m = model
    for k in _LEARNER_FIELDS:
        setattr(m, k, copy.deepcopy(snap[k]))
    if hasattr(m, "_n_updates"):
        m._n_updates = snap["_n_updates"]
    if snap["_last_original_obs"] is not None:
        m._last_original_obs = copy.deepcopy(snap["_last_original_obs"])
    random.setstate(snap["rng_python"])
    np.random.set_state(snap["rng_numpy"])
    torch.set_rng_state(snap["rng_torch"])
    m.action_space.np_random.bit_generator.state = copy.deepcopy(snap["rng_action_space"])
    venv.set_snapshot(snap["env"])
    venv._reset_seeds()
    mon = snap["monitor"]
    monitor.episode_returns = mon["episode_returns"].copy()
    monitor.episode_lengths = mon["episode_lengths"].copy()
    monitor.episode_count = mon["episode_count"]
    if vecnorm is not None and snap["vecnorm"] is not None:
        v, s = vecnorm, snap["vecnorm"]
        for k in ("obs_rms", "ret_rms"):
            if s[k] is not None:
                setattr(v, k, copy.deepcopy(s[k]))
        v.returns = s["returns"].copy()
        v.old_obs, v.old_reward = copy.deepcopy(s["old_obs"]), copy.deepcopy(s["old_reward"])


def write_checkpoint(run_dir: Path, snap: dict[str, Any], model: Any) -> None:
    """Write a checkpoint of ``snap`` (the model must be in the snapshot's state) and point
    ``latest.json`` at it; older checkpoints are removed."""
    steps = snap["num_timesteps"]
    root = run_dir / "checkpoints"
    target = root / f"step-{steps:012d}"
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    buf = io.BytesIO()
    model.save(buf)
    atomic_write_bytes(target / "model.zip", buf.getvalue())
    if getattr(model, "replay_buffer", None) is not None:
        buf = io.BytesIO()
        model.save_replay_buffer(buf)
        atomic_write_bytes(target / "replay_buffer.pkl", buf.getvalue())
    atomic_write_bytes(target / "train_state.pkl", pickle.dumps(snap))
    atomic_write_json(root / "latest.json", {"path": target.name, "timesteps": steps})
    for old in root.glob("step-*"):
        if old.name != target.name:
            shutil.rmtree(old, ignore_errors=True)


def read_latest(run_dir: Path) -> tuple[Path, dict[str, Any]]:
    """The folder of the latest checkpoint and its snapshot."""
    latest = json.loads((run_dir / "checkpoints" / "latest.json").read_text("utf-8"))
    folder = run_dir / "checkpoints" / latest["path"]
    return folder, pickle.loads((folder / "train_state.pkl").read_bytes())  # noqa: S301
