"""Learned policies: one file format, one loader, one controller.

The format (what ``headway train`` writes into a run folder, docs/control.md):

- ``model.zip`` / ``best_model.zip``: the Stable-Baselines3 model (last / best evaluation);
- ``normalization.json`` / ``best_normalization.json``: the observation normalisation that
  model expects, ``null`` when none: the policy sees
  ``clip((obs - obs_mean) / sqrt(obs_var + epsilon), -clip_obs, clip_obs)``;
- ``config.json``: the run's configuration; its ``algo`` names the SB3 algorithm, its
  ``policy`` the kind (``central``: one MLP over the network's observation, one action per
  controlled link; ``shared``: one network applied to every link's agent; absent = central),
  ``observation_size`` the model's observation entries (per agent for a shared policy), for a
  shared policy ``agent_features`` the names of those entries (an older shared run without
  them, or with others, observed other entries and is refused), and its
  ``env`` the environment options (only ``controlled_links`` and ``demand_scale_range``
  change the observation or the action);
- ``open_loop_base.json`` / ``best_open_loop_base.json``, only for a shared policy trained with
  an open-loop base (``headway train --algo twin``, docs/control-twin.md "The open-loop base"): an
  offset per agent and decision [action units], added to the network's mean action before the
  clip on the network it was trained on (the same agents and the same links, horizon and
  decisions: :func:`network_digest`), and left out on any other network, where the network
  alone acts.

A shared policy does not depend on the network's size: its controller runs on any scenario
(transfer). There it controls the saved ``controlled_links`` if they are all controllable links
of that scenario, else every controllable link.

:func:`load_policy` reads it. A model without ``config.json`` (trained elsewhere) is tried with
each loader of :data:`SB3_ALGORITHMS` and the default environment options. Run folders written
before ``normalization.json`` existed hold SB3's ``vecnormalize.pkl`` instead; it is read (and
a broken one is reported by name). :class:`LearnedController` turns a policy into a feedback
controller that decides every ``control_interval_steps`` steps, as the environment does.

SB3 and torch are imported only when a model is loaded.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from headway.control.controllers import BaseController
from headway.core.arrays.params import Params
from headway.core.files import atomic_write_bytes, atomic_write_json
from headway.core.simulation.state import State
from headway.envs.agents import AGENT_FEATURES, N_AGENT_FEATURES, observe_agents
from headway.envs.config import EnvConfig
from headway.envs.spaces import (
    action_space,
    action_to_headway,
    layout,
    observation_space,
    observe,
)
from headway.rl.config import POLICY_KINDS

__all__ = [
    "SB3_ALGORITHMS",
    "LearnedController",
    "LearnedPolicy",
    "ObservationNormalizer",
    "OpenLoopBase",
    "algo_class",
    "load_policy",
    "network_digest",
    "run_model_file",
    "save_policy",
]

#: SB3 algorithms tried, in this order, when a model has no ``config.json`` naming its algorithm.
SB3_ALGORITHMS: tuple[str, ...] = ("PPO", "SAC", "TD3", "A2C", "DDPG")
#: Saved objects a policy does not need for acting: not unpickled on load, so that models whose
#: learning-rate schedule was pickled from a module that has since moved still load.
_NOT_FOR_ACTING = {"learning_rate": 0.0, "lr_schedule": 0.0}


def algo_class(algo: str) -> Any:
    """The SB3 class of ``algo`` (``"ppo"``, ``"PPO"``, ...; ``"twin"``'s policies are PPO
    policies, :mod:`headway.rl.twin_learning`). Imports SB3."""
    import stable_baselines3 as sb3

    cls = getattr(sb3, "PPO" if algo.lower() == "twin" else algo.upper(), None)
    if cls is None:
        raise ValueError(f"{algo!r} is not a Stable-Baselines3 algorithm")
    return cls


@dataclass(frozen=True, eq=False)
class ObservationNormalizer:
    """The observation normalisation a policy was trained with (SB3 ``VecNormalize``):
    ``clip((obs - mean) / std, -clip, clip)`` as float32, with ``std = sqrt(var + eps)``."""

    mean: np.ndarray
    var: np.ndarray
    epsilon: float
    clip: float

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        std = np.sqrt(self.var + self.epsilon)
        return np.clip((obs - self.mean) / std, -self.clip, self.clip).astype(np.float32)

    def to_json(self) -> dict[str, Any]:
        """The ``normalization.json`` object."""
        return {"obs_mean": self.mean.tolist(), "obs_var": self.var.tolist(),
                "epsilon": self.epsilon, "clip_obs": self.clip}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ObservationNormalizer:
        return cls(np.asarray(d["obs_mean"], dtype=float), np.asarray(d["obs_var"], dtype=float),
                   float(d["epsilon"]), float(d["clip_obs"]))

    @classmethod
    def from_vec_normalize(cls, vec_normalize: Any | None) -> ObservationNormalizer | None:
        """From a ``VecNormalize`` wrapper; None when it does not normalise observations."""
        if vec_normalize is None or not getattr(vec_normalize, "norm_obs", False):
            return None
        rms = vec_normalize.obs_rms
        return cls(np.asarray(rms.mean, dtype=float).copy(), np.asarray(rms.var, dtype=float).copy(),
                   float(vec_normalize.epsilon), float(vec_normalize.clip_obs))


#: Column of the agents' observation that tells an open-loop base which decision it is at.
_TIME_LEFT = AGENT_FEATURES.index("time_left_fraction")


@dataclass(frozen=True, eq=False)
class OpenLoopBase:
    """The open-loop part of a shared policy on the network it was trained on
    (docs/control-twin.md, "The open-loop base"): ``action[k, a]`` is added to the network's mean
    action of agent ``a`` at decision ``k`` before the clip to [-1, 1] [action units: the range
    [-1, 1] spans the link's headway bounds]. The decision of a row of observations is the one
    whose ``time_left_fraction`` (the agents' observation entry) is nearest the row's, so the
    base needs nothing beyond the observations the network sees, in agent order.

    Attributes:
        agent_ids: (A,) the agents it was trained for (:attr:`AgentLayout.agent_ids`).
        time_left_fraction: (D,) each decision's ``(T - t) / T`` [-].
        action: (D, A) the offsets [action units].
        network_sha256: :func:`network_digest` of the network it was trained on.
    """

    agent_ids: tuple[str, ...]
    time_left_fraction: np.ndarray
    action: np.ndarray
    network_sha256: str

    def __post_init__(self) -> None:
        tl = np.asarray(self.time_left_fraction, dtype=float)
        a = np.asarray(self.action, dtype=float)
        if tl.ndim != 1 or a.shape != (tl.size, len(self.agent_ids)) or tl.size == 0:
            raise ValueError(f"an open-loop base needs (D,) times and (D, A) actions with A = "
                             f"{len(self.agent_ids)} agents; got {tl.shape} and {a.shape}")
        if not (np.all(np.isfinite(tl)) and np.all(np.isfinite(a))):
            raise ValueError("an open-loop base must hold finite numbers")
        object.__setattr__(self, "agent_ids", tuple(str(i) for i in self.agent_ids))
        object.__setattr__(self, "time_left_fraction", tl)
        object.__setattr__(self, "action", a)

    def offsets(self, obs: np.ndarray) -> np.ndarray:
        """(B x A,) the offsets of (B x A, F) agent observations (raw, before normalisation),
        rows in agent order within each of the B episodes [action units]."""
        o = np.asarray(obs)
        A = len(self.agent_ids)
        if o.ndim != 2 or o.shape[0] % A:
            raise ValueError(f"the open-loop base of {A} agents got observations of shape "
                             f"{o.shape}; expected (B x {A}, F)")
        k = np.abs(o[:, _TIME_LEFT, None] - self.time_left_fraction[None]).argmin(axis=1)
        return self.action[k, np.arange(o.shape[0]) % A]

    def to_json(self) -> dict[str, Any]:
        """The ``open_loop_base.json`` object."""
        return {"units": "action (the range [-1, 1] spans each link's headway bounds), added "
                         "to the policy's mean action before the clip",
                "agent_ids": list(self.agent_ids),
                "time_left_fraction": self.time_left_fraction.tolist(),
                "action": self.action.tolist(), "network_sha256": self.network_sha256}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> OpenLoopBase:
        return cls(tuple(d["agent_ids"]), np.asarray(d["time_left_fraction"], dtype=float),
                   np.asarray(d["action"], dtype=float), str(d["network_sha256"]))


def network_digest(params: Params) -> str:
    """SHA-256 of what an open-loop base is tied to: the links (ids, ends, length, lanes,
    speed, jam density, headways and their bounds), the time step, horizon and decision
    interval. Demand and route-choice settings are left out: a base applies on days that
    differ, as a schedule does."""
    import hashlib

    net = params.network
    h = hashlib.sha256()
    for text in (net.link_ids, net.node_ids):
        h.update("\x1f".join(text).encode("utf-8") + b"\x1e")
    for arr in (net.link_from, net.link_to, net.link_length_m, net.link_lanes,
                net.link_free_flow_speed_mps, net.link_jam_density_vpm, net.link_human_headway_m,
                net.link_av_headway_min_m, net.link_av_headway_max_m, net.link_controllable,
                np.array([params.dt_s, params.horizon_steps, params.control_interval_steps],
                         dtype=float)):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    return h.hexdigest()


def _prefix(model_path: Path) -> str:
    """``model.zip`` -> ``""``, ``best_model.zip`` -> ``"best_"``, ``x.zip`` -> ``"x_"``."""
    stem = model_path.stem
    return stem[: -len("model")] if stem.endswith("model") else f"{stem}_"


def normalization_path(model_path: Path) -> Path:
    """Where the normalisation of ``model_path`` is written (format in the module doc)."""
    return model_path.with_name(f"{_prefix(model_path)}normalization.json")


def base_path(model_path: Path) -> Path:
    """Where the open-loop base of ``model_path`` is written (format in the module doc)."""
    return model_path.with_name(f"{_prefix(model_path)}open_loop_base.json")


def save_policy(model_path: Path, model: Any, vec_normalize: Any | None,
                base: OpenLoopBase | None = None) -> None:
    """Write ``model_path`` (an SB3 model), its normalisation file and its open-loop base (if
    any; an older base file of that name is removed), atomically."""
    norm = ObservationNormalizer.from_vec_normalize(vec_normalize)
    atomic_write_json(normalization_path(model_path), None if norm is None else norm.to_json())
    if base is not None:
        atomic_write_json(base_path(model_path), base.to_json())
    else:
        base_path(model_path).unlink(missing_ok=True)
    import io

    buf = io.BytesIO()
    model.save(buf)
    atomic_write_bytes(model_path, buf.getvalue())


def _read_normalizer(model_path: Path) -> ObservationNormalizer | None:
    path = normalization_path(model_path)
    if path.is_file():
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            return None if data is None else ObservationNormalizer.from_json(data)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{path}: not a normalisation file ({exc})") from None
    legacy = model_path.with_name(f"{_prefix(model_path)}vecnormalize.pkl")
    if not legacy.is_file():
        return None
    try:
        vn = pickle.loads(legacy.read_bytes())  # noqa: S301 - the user's own training output
    except Exception as exc:  # noqa: BLE001 - any unpickling failure
        raise ValueError(f"{legacy}: cannot read the VecNormalize statistics of this older run "
                         f"folder ({type(exc).__name__}: {exc})") from None
    return ObservationNormalizer.from_vec_normalize(vn)


def _read_base(model_path: Path) -> OpenLoopBase | None:
    path = base_path(model_path)
    if not path.is_file():
        return None
    try:
        return OpenLoopBase.from_json(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not an open-loop base file ({exc})") from None


def _read_config(folder: Path) -> tuple[str | None, EnvConfig, str, tuple[str, ...] | None]:
    """The algorithm, environment options, policy kind and agent features in
    ``folder/config.json`` (None, defaults, central and None if there is none). Unknown
    environment options are ignored (a newer version's file); an unknown policy kind raises
    ``ValueError``."""
    path = folder / "config.json"
    if not path.is_file():
        return None, EnvConfig(), "central", None
    try:
        cfg = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(cfg, dict):
        return None, EnvConfig(), "central", None
    algo = cfg.get("algo")
    env = cfg.get("env")
    kind = cfg.get("policy", "central")
    if kind not in POLICY_KINDS:
        raise ValueError(f"{path}: unknown policy kind {kind!r} (central or shared)")
    known = {k: v for k, v in env.items() if k in EnvConfig.__dataclass_fields__} if isinstance(
        env, dict) else {}
    names = cfg.get("agent_features")
    features = tuple(str(n) for n in names) if isinstance(names, list) else None
    return (algo if isinstance(algo, str) else None), EnvConfig.from_dict(known), str(kind), \
        features


@dataclass(frozen=True, eq=False)
class LearnedPolicy:
    """A trained SB3 model with its observation normalisation and environment options.

    ``act(obs)`` maps (B, D) observations (as :func:`headway.envs.spaces.observe` makes them) to
    (B, A) actions in [-1, 1]; ``controller(params)`` gives a feedback controller for
    :func:`headway.core.simulation.dynamics.rollout`. A policy with an open-loop base acts only once
    told its network, :meth:`for_network` (the controller does that).
    """

    model: Any
    normalizer: ObservationNormalizer | None
    env_config: EnvConfig
    algorithm: str
    """SB3 class name, e.g. ``"PPO"``."""
    path: Path
    kind: str = "central"
    """``central`` or ``shared`` (module doc)."""
    agent_features: tuple[str, ...] | None = AGENT_FEATURES
    """A shared policy's observation entries (``config.json``'s ``agent_features``; None: not
    recorded, an older version's)."""
    base: OpenLoopBase | None = None
    """The open-loop base (``open_loop_base.json``), None without one."""
    base_on: bool | None = None
    """Whether the base applies on the network :meth:`for_network` was given (None: not told)."""

    def for_network(self, params: Params) -> LearnedPolicy:
        """This policy on ``params``' network: its open-loop base on if the agents there are
        the ones it was trained for, else off (the network alone acts)."""
        if self.base is None:
            return self
        if self.kind != "shared":
            raise ValueError(f"{self.path}: an open-loop base belongs to a shared policy")
        from headway.envs.agents import agent_layout

        ids = agent_layout(params, _transfer_config(self.env_config, params)).agent_ids
        same = tuple(ids) == self.base.agent_ids and \
            network_digest(params) == self.base.network_sha256
        return replace(self, base_on=same)

    def act(self, obs: np.ndarray, deterministic: bool = True,
            clip: bool = True) -> np.ndarray:
        """(B, D) observations -> (B, A) actions (the policy's mean action by default, plus
        the open-loop base where it is on).

        Args:
            clip: clip to the action space [-1, 1], as SB3's ``predict`` does; False gives the
                action the policy computed (a Gaussian policy's mean may lie outside).
        """
        raw = np.asarray(obs, dtype=np.float32)
        o = raw if self.normalizer is None else self.normalizer(raw)
        if self.base is not None:
            if self.base_on is None:
                raise ValueError(
                    f"{self.path}: this policy carries an open-loop base for the network it "
                    "was trained on; call policy.for_network(params) before act()")
            if self.base_on:
                action = self._unclipped(o, deterministic).reshape(o.shape[0], -1)
                action = action + self.base.offsets(raw)[:, None]
                return np.clip(action, -1.0, 1.0) if clip else action
        if clip:
            action, _ = self.model.predict(o, deterministic=deterministic)
        else:
            action = self._unclipped(o, deterministic)
        return np.asarray(action, dtype=float).reshape(o.shape[0], -1)

    def _unclipped(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        """SB3's ``predict`` without its final clip to the action space (a squashed policy,
        SAC or TD3, is mapped onto the space as ``predict`` maps it, so it never leaves it)."""
        import torch

        policy = self.model.policy
        policy.set_training_mode(False)
        obs_t, _ = policy.obs_to_tensor(obs)
        with torch.no_grad():
            action = policy._predict(obs_t, deterministic=deterministic).cpu().numpy()
        if getattr(policy, "squash_output", False):
            action = policy.unscale_action(action)
        return np.asarray(action)

    def controller(self, params: Params) -> LearnedController:
        """A :class:`LearnedController` of this policy, reset for ``params``."""
        ctrl = LearnedController.from_policy(self)
        ctrl.reset(params)
        return ctrl


def load_policy(path: Path | str, which: Literal["best", "last"] = "best",
                algorithm: str | None = None, device: str = "cpu") -> LearnedPolicy:
    """Load a policy: a run folder (its ``best_model.zip``, :func:`run_model_file`, or, with
    ``which="last"``, ``model.zip``) or a model file (module doc for the format).

    Raises:
        FileNotFoundError: no such model file.
        ValueError: no SB3 loader can read it, or a normalisation file is broken (the message
            names the file).
    """
    p = Path(path)
    # A folder's best policy is run_model_file's: the one file `evaluate -c DIR` and
    # `reproduce` both score.
    model_path = (run_model_file(p) if which == "best" else p / "model.zip") if p.is_dir() \
        else p
    if not model_path.is_file():
        raise FileNotFoundError(f"{model_path}: no such model file")
    saved_algo, env, kind, features = _read_config(model_path.parent)
    names = [a.upper() for a in (algorithm, saved_algo) if a is not None][:1]
    names += [a for a in SB3_ALGORITHMS if a not in names]
    errors = []
    for name in names:
        try:
            cls = algo_class(name)
            model = cls.load(str(model_path), device=device, custom_objects=_NOT_FOR_ACTING)
        except Exception as exc:  # noqa: BLE001 - any loader failure means "try the next"
            errors.append(f"{name}: {type(exc).__name__}")
            continue
        return LearnedPolicy(model, _read_normalizer(model_path), env, name, model_path, kind,
                             features, _read_base(model_path))
    raise ValueError(f"{model_path}: no SB3 loader could read it ({'; '.join(errors)})")


def run_model_file(path: Path | str) -> Path:
    """The model file a controller spec names: a model file itself, or a run folder's
    ``best_model.zip`` (the policy :func:`load_policy` and ``headway reproduce`` take), or its
    ``model.zip`` while training has not written the best one yet."""
    p = Path(path)
    if not p.is_dir():
        return p
    best = p / "best_model.zip"
    return best if best.is_file() else p / "model.zip"


class LearnedController(BaseController):
    """A learned policy as a controller [needs the ``rl`` extra].

    At each decision step (``step % params.control_interval_steps == 0``) the policy maps the
    observation (:func:`headway.envs.spaces.observe`) to an action in [-1, 1] per controlled
    link, which :func:`headway.envs.spaces.action_to_headway` maps to AV headways [m]; the
    headway is held until the next decision, as in the environment it was trained in.
    ``requested_m_`` holds the (B, L) headways of the last decision before the action's clip
    to [-1, 1] [m] (:class:`headway.control.clipping.ClipMonitor` reports when they leave the
    bounds).

    Args:
        model_path: a model file, or a run folder (its ``best_model.zip``, else its
            ``model.zip``: :func:`run_model_file`); loaded at the first :meth:`reset` by
            :func:`load_policy`.
        algorithm: SB3 class name (``"PPO"``, ...) to skip the look-up.
        env_config: environment options, overriding the run's ``config.json``.
        deterministic: use the policy's mean action (True) or sample it.
        device: torch device for inference.
        name: label for tables; default the path (for a folder, with the file's name).
    """

    def __init__(self, model_path: str | Path, algorithm: str | None = None,
                 env_config: EnvConfig | None = None, deterministic: bool = True,
                 device: str = "cpu", name: str | None = None) -> None:
        path = Path(model_path)
        if algorithm is not None and not isinstance(algorithm, str):
            raise TypeError("algorithm must be an SB3 class name such as 'PPO'")
        self.model_path = run_model_file(path)
        self.algorithm = algorithm
        self.env_config = env_config
        self.deterministic = bool(deterministic)
        self.device = device
        default = f"{model_path} ({self.model_path.name})" if path.is_dir() else str(model_path)
        self.name = name if name is not None else default
        self.policy_: LearnedPolicy | None = None

    @classmethod
    def from_policy(cls, policy: LearnedPolicy, name: str = "learned") -> LearnedController:
        """A controller of a policy already in memory (no file is read)."""
        ctrl = cls(policy.path, policy.algorithm, name=name)
        ctrl.policy_ = policy
        return ctrl

    def load(self) -> LearnedPolicy:
        """Load (once) and return the policy."""
        if self.policy_ is None:
            self.policy_ = load_policy(self.model_path, algorithm=self.algorithm,
                                       device=self.device)
        return self.policy_

    @property
    def algorithm_(self) -> str:
        """SB3 class name of the loaded model."""
        return self.load().algorithm

    @property
    def env_config_(self) -> EnvConfig:
        """The environment options in use (``env_config`` if given, else the run's)."""
        return self.env_config if self.env_config is not None else self.load().env_config

    def reset(self, params: Params, batch_size: int = 1) -> None:
        super().reset(params, batch_size)
        self.requested_m_: np.ndarray | None = None
        policy = self.policy_ = self.load().for_network(params)
        model = policy.model
        n_obs = int(np.prod(model.observation_space.shape))
        n_act = int(np.prod(model.action_space.shape))
        if policy.kind == "shared":
            self.config_ = _transfer_config(self.env_config_, params)
            if (n_obs, n_act) != (N_AGENT_FEATURES, 1):
                raise ValueError(
                    f"{self.model_path}: the shared policy observes {n_obs} entries and sets "
                    f"{n_act} per agent; this version's agents observe {N_AGENT_FEATURES} and set "
                    "1 (a model of another version?)")
            if policy.agent_features != AGENT_FEATURES:
                raise ValueError(
                    f"{self.model_path}: the shared policy was trained on another version's "
                    "agent observation (its entries are not this version's "
                    "headway.envs.agents.AGENT_FEATURES); retrain it")
            base = layout(params, self.config_).base_headway_m
            self.held_m_: np.ndarray | None = np.ascontiguousarray(
                np.broadcast_to(base, (self.batch_size_, base.size)))
            return
        self.config_ = self.env_config_
        want_obs = int(np.prod(observation_space(params, self.config_).shape))
        want_act = int(np.prod(action_space(params, self.config_).shape))
        if (n_obs, n_act) != (want_obs, want_act):
            raise ValueError(
                f"{self.model_path}: the model has {n_obs} observations and {n_act} actions, the "
                f"scenario {want_obs} and {want_act} (trained on another scenario?)"
            )
        self.held_m_ = None

    def headway_m(self, state: State, step: int) -> np.ndarray:
        p = self._params()
        B = state.batch_size
        held = self.held_m_
        policy = self.load()
        if policy.kind == "shared":
            assert held is not None
            if held.shape[0] != B:
                held = np.repeat(held[:1], B, axis=0)
            if int(step) % p.control_interval_steps == 0:
                obs = observe_agents(state, p, self.config_, held)  # (B, A, F)
                action = policy.act(obs.reshape(-1, N_AGENT_FEATURES), self.deterministic,
                                    clip=False)
                held = self._decide(action.reshape(B, -1), p)
            self.held_m_ = held
            return held.copy()
        if held is None or held.shape[0] != B or int(step) % p.control_interval_steps == 0:
            action = policy.act(observe(state, p, self.config_), self.deterministic,
                                clip=False).reshape(B, -1)
            held = self._decide(action, p)
            self.held_m_ = held
        return held.copy()

    def _decide(self, action: np.ndarray, params: Params) -> np.ndarray:
        """The (B, L) headway of a (B, A) action not yet clipped to [-1, 1] [m] (the clip is
        :func:`headway.envs.spaces.action_to_headway`'s, the one SB3's ``predict`` makes);
        keeps the headway the policy asked for in :attr:`requested_m_`."""
        self.requested_m_ = action_to_headway(action, params, self.config_, clip=False)
        return np.ascontiguousarray(action_to_headway(action, params, self.config_), dtype=float)


def _transfer_config(config: EnvConfig, params: Params) -> EnvConfig:
    """A shared policy's options on ``params``: its ``controlled_links`` if they are all
    controllable links there, else every controllable link (module doc)."""
    links = config.controlled_links
    if links is None:
        return config
    net = params.network
    ok = {lid for lid, c in zip(net.link_ids, net.link_controllable, strict=True) if c}
    return config if set(links) <= ok else replace(config, controlled_links=None)
