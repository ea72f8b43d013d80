"""Controllers of the AV headway (one interface) and open-loop reference optimisers (DESIGN §2).

Every controller implements :class:`Controller`: ``reset(params, batch_size)`` before an episode,
then ``headway_m(state, step) -> (B, L)`` AV headways [m] per step. A controller is also callable as
``controller(state, step)``, so it is the feedback callable that :func:`headway.dynamics.rollout`
accepts::

    ctrl = MinimumController()
    result = simulate(ctrl, params)          # resets, then rollout(params, ctrl, state)

Controllers: :class:`UniformController` (AV = human headway, the paper's baseline 1),
:class:`MinimumController` (``av_headway_min_m``, baseline 2), :class:`MaximumController`,
:class:`ConstantController` (one headway, or one per link), :class:`ScheduleController` (an open-loop
schedule, array or ``step,link,av_headway_m`` CSV) and :class:`LearnedController` (a
Stable-Baselines3 ``model.zip``; SB3 is imported only when it loads). :func:`controller_from_spec`
parses the command-line specs.

References (the bounds a control engineer asks for):

- :class:`ConstantOptimizer`: the best constant headway per link (grid, coordinate search, then
  CMA-ES over the L controllable links; every candidate set is one batched rollout).
- :class:`ScheduleOptimizer`: the best open-loop schedule, one headway per controllable link per
  decision (a decision holds for ``params.control_interval_steps`` steps), by CMA-ES (``cma``)
  started at the best constant, each population evaluated in ONE batched rollout. On a
  deterministic scenario no feedback policy can beat the best open-loop schedule, so it bounds what
  a learned policy can reach.

Units: headways [m], TTT [veh·h], density sum [veh/m · steps] (paper eq. 8), time [s].
"""

from __future__ import annotations

import io
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from headway.core.dynamics import Rollout, initial_state, rollout
from headway.core.files import atomic_write_bytes
from headway.core.params import Params, make_params
from headway.core.scenario import Scenario
from headway.core.schedule import read_schedule_csv
from headway.core.state import State

__all__ = [
    "BaseController",
    "ConstantController",
    "ConstantOptimizer",
    "Controller",
    "Evaluation",
    "HistoryRecord",
    "LearnedController",
    "MaximumController",
    "MinimumController",
    "OBJECTIVES",
    "ObservationNormalizer",
    "OptimizeResult",
    "ScheduleController",
    "ScheduleOptimizer",
    "UniformController",
    "controller_from_spec",
    "evaluate_controllers",
    "evaluate_schedules",
    "expand_decisions",
    "improvement_pct",
    "num_decisions",
    "plot_convergence",
    "simulate",
]

Objective = Literal["ttt", "density_sum"]
#: Objectives an optimiser can minimise: TTT [veh·h] or the paper's eq. 8 density sum.
OBJECTIVES: tuple[str, ...] = ("ttt", "density_sum")
#: Candidates per batched rollout at most (bounds memory on long horizons).
MAX_BATCH = 256
#: SB3 algorithms tried, in this order, when a model has no ``config.json`` naming its algorithm.
SB3_ALGORITHMS: tuple[str, ...] = ("PPO", "SAC", "TD3", "A2C", "DDPG")


def _as_params(scenario_or_params: Scenario | Params) -> Params:
    if isinstance(scenario_or_params, Params):
        return scenario_or_params
    if isinstance(scenario_or_params, Scenario):
        return make_params(scenario_or_params)
    raise TypeError(f"expected a Scenario or Params, got {type(scenario_or_params).__name__}")


# ---------------------------------------------------------------------------- controllers


@runtime_checkable
class Controller(Protocol):
    """What every controller implements. Use it as ``rollout``'s callable after ``reset``."""

    name: str

    def reset(self, params: Params, batch_size: int = 1) -> None:
        """Prepare an episode of ``batch_size`` parallel states of the scenario ``params``."""
        ...

    def headway_m(self, state: State, step: int) -> np.ndarray:
        """(B, L) AV headway per link [m] to apply during ``step`` (0-based)."""
        ...

    def __call__(self, state: State, step: int) -> np.ndarray:
        """Same as :meth:`headway_m` (the ``rollout`` callable signature)."""
        ...


class BaseController:
    """Shared plumbing: ``reset`` stores ``params_`` and ``batch_size_``; ``__call__`` delegates.

    Subclasses implement :meth:`headway_m` and may extend :meth:`reset` (call ``super()``).
    Returned arrays are new, C-contiguous, float64, shape (B, L) with B = ``state.batch_size``.
    Non-controllable links may hold any value: the dynamics uses the human headway there.
    """

    name: str = "controller"

    def reset(self, params: Params, batch_size: int = 1) -> None:
        if not isinstance(params, Params):
            raise TypeError(f"reset needs dynamics Params, got {type(params).__name__}")
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.params_ = params
        self.batch_size_ = int(batch_size)

    def headway_m(self, state: State, step: int) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, state: State, step: int) -> np.ndarray:
        return self.headway_m(state, step)

    def _params(self) -> Params:
        p = getattr(self, "params_", None)
        if p is None:
            raise RuntimeError(f"{type(self).__name__}: call reset(params, batch_size) first")
        return p

    @staticmethod
    def _tile(row_m: np.ndarray, batch_size: int) -> np.ndarray:
        return np.ascontiguousarray(np.broadcast_to(row_m, (batch_size, row_m.shape[-1])),
                                    dtype=float)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class _FixedRowController(BaseController):
    """A controller whose headway is one fixed (L,) row computed at reset."""

    def _row(self, params: Params) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset(self, params: Params, batch_size: int = 1) -> None:
        super().reset(params, batch_size)
        self.row_m_ = np.asarray(self._row(params), dtype=float).copy()

    def headway_m(self, state: State, step: int) -> np.ndarray:
        self._params()
        return self._tile(self.row_m_, state.batch_size)


class UniformController(_FixedRowController):
    """Paper baseline 1: the AV headway equals the human headway on every link [m]."""

    name = "uniform"

    def _row(self, params: Params) -> np.ndarray:
        return params.network.link_human_headway_m


class MinimumController(_FixedRowController):
    """Paper baseline 2: every controllable link at its minimum AV headway ``av_headway_min_m``."""

    name = "minimum"

    def _row(self, params: Params) -> np.ndarray:
        return params.network.link_av_headway_min_m


class MaximumController(_FixedRowController):
    """Every controllable link at its maximum AV headway ``av_headway_max_m`` [m]."""

    name = "maximum"

    def _row(self, params: Params) -> np.ndarray:
        return params.network.link_av_headway_max_m


class ConstantController(_FixedRowController):
    """A constant AV headway: one value for all links or one per link [m].

    Values outside a link's ``[av_headway_min_m, av_headway_max_m]`` are clipped by the dynamics.

    Args:
        headway_m: a positive scalar, or an (L,) array in the scenario's link order [m].
        name: label for tables; default ``constant:<values>``.
    """

    def __init__(self, headway_m: float | Sequence[float] | np.ndarray,
                 name: str | None = None) -> None:
        h = np.atleast_1d(np.asarray(headway_m, dtype=float))
        if h.ndim != 1 or h.size == 0:
            raise ValueError(f"constant headway must be a scalar or a 1-D array, got shape {h.shape}")
        if not np.all(np.isfinite(h)) or np.any(h <= 0):
            raise ValueError(f"constant headway must be positive and finite [m], got {h.tolist()}")
        self.headway_values_m = h
        self.name = name if name is not None else "constant:" + ",".join(f"{v:g}" for v in h)

    def _row(self, params: Params) -> np.ndarray:
        L = params.network.num_links
        h = self.headway_values_m
        if h.size == 1:
            return np.full(L, float(h[0]))
        if h.size != L:
            raise ValueError(f"{self.name}: {h.size} headways given for a network of {L} links")
        return h


class ScheduleController(BaseController):
    """An open-loop schedule: a (T, L) array of AV headways per step [m], or a schedule CSV.

    The CSV (``step,link,av_headway_m``, see :mod:`headway.io`) is read at :meth:`reset`, when the
    scenario is known. Past the schedule's last row the last row is held.

    Args:
        schedule: (T, L) array [m] with T = the scenario's horizon, or a CSV path.
        name: label for tables; default the file name, or ``schedule``.
    """

    def __init__(self, schedule: np.ndarray | str | Path, name: str | None = None) -> None:
        if isinstance(schedule, str | Path):
            self.path = Path(schedule)
            self.schedule_m = None
            default = str(schedule)
        else:
            arr = np.asarray(schedule, dtype=float)
            if arr.ndim != 2 or arr.shape[0] == 0:
                raise ValueError(f"a schedule must have shape (T, L), got {arr.shape}")
            if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                raise ValueError("a schedule must hold positive, finite headways [m]")
            self.path = None
            self.schedule_m = arr.copy()
            default = "schedule"
        self.name = name if name is not None else default

    def reset(self, params: Params, batch_size: int = 1) -> None:
        super().reset(params, batch_size)
        if self.path is not None:
            sched = read_schedule_csv(self.path, params)
        else:
            sched = self.schedule_m
        T, L = params.horizon_steps, params.network.num_links
        if sched.shape != (T, L):
            raise ValueError(f"{self.name}: schedule has shape {sched.shape}; the scenario needs "
                             f"(T={T}, L={L})")
        self.schedule_m_ = np.ascontiguousarray(sched, dtype=float)

    def headway_m(self, state: State, step: int) -> np.ndarray:
        self._params()
        k = min(max(int(step), 0), self.schedule_m_.shape[0] - 1)
        return self._tile(self.schedule_m_[k], state.batch_size)


@dataclass(frozen=True, eq=False)
class ObservationNormalizer:
    """The observation normalisation a policy was trained with (SB3 ``VecNormalize``):
    ``clip((obs - mean) / std, -clip, clip)`` as float32, with ``std = sqrt(var + eps)``."""

    mean: np.ndarray
    std: np.ndarray
    clip: float

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / self.std, -self.clip, self.clip).astype(np.float32)

    @classmethod
    def from_stats(cls, mean: Any, var: Any, epsilon: float, clip: float) -> ObservationNormalizer:
        return cls(np.asarray(mean, dtype=float).copy(),
                   np.sqrt(np.asarray(var, dtype=float) + float(epsilon)), float(clip))

    @classmethod
    def from_vec_normalize(cls, vec_normalize: Any | None) -> ObservationNormalizer | None:
        """From a ``VecNormalize`` wrapper; None when it does not normalise observations."""
        if vec_normalize is None or not getattr(vec_normalize, "norm_obs", False):
            return None
        rms = vec_normalize.obs_rms
        return cls.from_stats(rms.mean, rms.var, vec_normalize.epsilon, vec_normalize.clip_obs)


class LearnedController(BaseController):
    """A learned policy: a Stable-Baselines3 model file (``model.zip``) [needs the ``rl`` extra].

    At each decision step (``step % params.control_interval_steps == 0``) the policy maps the RL
    observation (:func:`headway.env.observe`) to an action in [-1, 1] per controlled link, which
    :func:`headway.env.action_to_headway` maps to AV headways [m]; the headway is held until the
    next decision, as in the environment it was trained in.

    ``config.json`` beside the model, when present, gives the algorithm (key ``algorithm`` or
    ``algo``) and the environment options (key ``env``, ``env_config`` or ``env_options``: an
    :class:`headway.env.EnvConfig` dict; only ``controlled_links`` and ``demand_scale_range``
    change the observation or the action). Without an algorithm, the loaders in
    :data:`SB3_ALGORITHMS` are tried in turn. Observation statistics saved by SB3's
    ``VecNormalize`` beside the model (``model.zip`` -> ``vecnormalize.pkl``, ``best_model.zip``
    -> ``best_vecnormalize.pkl``, the layout of :mod:`headway.train` run folders) are applied
    to the observation as in training: ``clip((obs - mean) / sqrt(var + eps), -clip, clip)``.

    Args:
        model_path: path of the ``.zip`` (or of a folder holding ``model.zip``).
        algorithm: SB3 class name (``"PPO"``, ...) to skip the look-up.
        env_config: environment options (an ``EnvConfig`` or its dict), overriding config.json.
        deterministic: use the policy's mean action (True) or sample it.
        device: torch device for inference.
        name: label for tables; default the path.
    """

    def __init__(self, model_path: str | Path, algorithm: str | None = None,
                 env_config: Any = None, deterministic: bool = True, device: str = "cpu",
                 name: str | None = None) -> None:
        path = Path(model_path)
        if path.is_dir():
            path = path / "model.zip"
        if algorithm is not None and not isinstance(algorithm, str):
            raise TypeError("algorithm must be an SB3 class name such as 'PPO'")
        self.model_path = path
        self.algorithm = algorithm
        self.env_config = env_config
        self.deterministic = bool(deterministic)
        self.device = device
        self.name = name if name is not None else str(model_path)

    # --- loading
    def _config_json(self) -> dict[str, Any]:
        cfg = self.model_path.parent / "config.json"
        if not cfg.is_file():
            return {}
        try:
            data = json.loads(cfg.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ValueError(f"{cfg}: not readable JSON ({exc})") from None
        return data if isinstance(data, dict) else {}

    def _algorithm_names(self, cfg: dict[str, Any]) -> list[str]:
        if self.algorithm is not None:
            return [self.algorithm.upper()]
        names: list[str] = []
        for key in ("algorithm", "algo"):
            v = cfg.get(key)
            if isinstance(v, str):
                names.append(v.upper())
                break
        return names + [a for a in SB3_ALGORITHMS if a not in names]

    def _env_config(self, cfg: dict[str, Any]) -> Any:
        from headway.env import EnvConfig

        c = self.env_config
        if c is None:
            for key in ("env", "env_config", "env_options"):
                if isinstance(cfg.get(key), dict):
                    c = cfg[key]
                    break
        if c is None:
            return EnvConfig()
        if isinstance(c, EnvConfig):
            return c
        known = {k: v for k, v in dict(c).items() if k in EnvConfig.__dataclass_fields__}
        return EnvConfig.from_dict(known)

    def load(self) -> Any:
        """Load (once) and return the SB3 model. Raises ValueError if no loader can read it."""
        if getattr(self, "model_", None) is not None:
            return self.model_
        if not self.model_path.is_file():
            raise ValueError(f"{self.model_path}: model file not found")
        cfg = self._config_json()
        self.env_config_ = self._env_config(cfg)
        import stable_baselines3 as sb3  # lazy: torch is heavy

        errors = []
        for algo in self._algorithm_names(cfg):
            cls = getattr(sb3, algo, None)
            if cls is None:
                errors.append(f"{algo}: not an SB3 algorithm")
                continue
            try:
                self.model_ = cls.load(str(self.model_path), device=self.device)
            except Exception as exc:  # noqa: BLE001 - any loader failure means "try the next"
                errors.append(f"{algo}: {type(exc).__name__}")
                continue
            self.algorithm_ = algo
            self.obs_norm_ = self._load_normalizer()
            return self.model_
        raise ValueError(f"{self.model_path}: no SB3 loader could read it ({'; '.join(errors)})")

    def normalizer_path(self) -> Path:
        """Where SB3 ``VecNormalize`` statistics for this model would be."""
        stem = self.model_path.stem
        prefix = stem[: -len("model")] if stem.endswith("model") else f"{stem}_"
        return self.model_path.with_name(f"{prefix}vecnormalize.pkl")

    def _load_normalizer(self) -> ObservationNormalizer | None:
        path = self.normalizer_path()
        if not path.is_file():
            return None
        import pickle

        try:
            vn = pickle.loads(path.read_bytes())  # noqa: S301 - the user's own training output
        except Exception as exc:  # noqa: BLE001
            raise ValueError(f"{path}: cannot read VecNormalize statistics ({exc})") from None
        return ObservationNormalizer.from_vec_normalize(vn)

    def _policy_input(self, obs: np.ndarray) -> np.ndarray:
        norm = self.obs_norm_
        return np.asarray(obs, dtype=np.float32) if norm is None else norm(obs)

    @classmethod
    def from_model(cls, model: Any, normalizer: ObservationNormalizer | None, env_config: Any,
                   name: str = "learned") -> LearnedController:
        """A controller around an SB3 model already in memory (e.g. from
        :func:`headway.train.load_policy`), without reading any file."""
        ctrl = cls(Path(name), env_config=env_config, name=name)
        ctrl.model_ = model
        ctrl.obs_norm_ = normalizer
        ctrl.env_config_ = ctrl._env_config({})
        return ctrl

    def reset(self, params: Params, batch_size: int = 1) -> None:
        from headway import env as henv  # lazy: gymnasium is only needed here

        super().reset(params, batch_size)
        model = self.load()
        self.env_ = henv
        n_obs = int(np.prod(model.observation_space.shape))
        n_act = int(np.prod(model.action_space.shape))
        want_obs = int(np.prod(henv.observation_space(params, self.env_config_).shape))
        want_act = int(np.prod(henv.action_space(params, self.env_config_).shape))
        if (n_obs, n_act) != (want_obs, want_act):
            raise ValueError(
                f"{self.model_path}: the model has {n_obs} observations and {n_act} actions, the "
                f"scenario {want_obs} and {want_act} (trained on another scenario?)"
            )
        self.held_m_: np.ndarray | None = None

    def headway_m(self, state: State, step: int) -> np.ndarray:
        p = self._params()
        B = state.batch_size
        held = self.held_m_
        if held is None or held.shape[0] != B or int(step) % p.control_interval_steps == 0:
            obs = self._policy_input(self.env_.observe(state, p, self.env_config_))
            action, _ = self.model_.predict(obs, deterministic=self.deterministic)
            action = np.asarray(action, dtype=float).reshape(B, -1)
            held = np.ascontiguousarray(
                self.env_.action_to_headway(action, p, self.env_config_), dtype=float
            )
            self.held_m_ = held
        return held.copy()


# ----------------------------------------------------------------------------- specs


_SPEC_HELP = ("uniform, minimum, maximum, constant:<metres>[,<metres>...], a number of metres, "
              "a schedule CSV or an SB3 model.zip")


def controller_from_spec(spec: str, scenario: Scenario | Params | None = None) -> BaseController:
    """Parse a command-line controller spec.

    Specs: ``uniform``; ``minimum`` (``min``); ``maximum`` (``max``); ``constant:<m>`` or a bare
    number of metres (all links); ``constant:<m1>,<m2>,...`` (one per link); a path to a schedule
    CSV (``*.csv``); a path to an SB3 model (``*.zip``, or a folder holding ``model.zip``).

    With ``scenario`` given, the controller is checked against it (link count, CSV contents,
    model observation size) so that errors show before any simulation. Raises ValueError (with a
    one-line message) on a bad spec.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"controller spec must be {_SPEC_HELP}")
    text = spec.strip()
    key = text.lower()
    ctrl: BaseController
    if key == "uniform":
        ctrl = UniformController()
    elif key in ("minimum", "min"):
        ctrl = MinimumController()
    elif key in ("maximum", "max"):
        ctrl = MaximumController()
    elif key.startswith("constant:") or _is_number(text):
        body = text.split(":", 1)[1] if key.startswith("constant:") else text
        try:
            values = [float(v) for v in body.split(",")]
        except ValueError:
            raise ValueError(f"controller {spec!r}: constant:<metres> needs numbers") from None
        ctrl = ConstantController(values if len(values) > 1 else values[0], name=text)
    else:
        path = Path(text)
        if path.suffix.lower() == ".zip" or path.is_dir():
            if not (path / "model.zip" if path.is_dir() else path).is_file():
                raise ValueError(f"controller {spec!r}: model file not found")
            ctrl = LearnedController(path, name=text)
        elif path.suffix.lower() == ".csv" or path.is_file():
            if not path.is_file():
                raise ValueError(f"controller {spec!r}: schedule file not found")
            ctrl = ScheduleController(path, name=text)
        else:
            raise ValueError(f"controller {spec!r}: expected {_SPEC_HELP}")
    if scenario is not None:
        ctrl.reset(_as_params(scenario), 1)
    return ctrl


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# ---------------------------------------------------------------------------- simulation


def simulate(controller: Controller, scenario_or_params: Scenario | Params,
             batch_size: int = 1, record_cells: bool = True) -> Rollout:
    """Reset ``controller`` and simulate the scenario's horizon with it as the feedback callable."""
    p = _as_params(scenario_or_params)
    controller.reset(p, batch_size)
    return rollout(p, controller, state=initial_state(p, batch_size), record_cells=record_cells)


def num_decisions(params: Params) -> int:
    """Number of headway decisions in an episode: ceil(T / control_interval_steps)."""
    return -(-params.horizon_steps // params.control_interval_steps)


def expand_decisions(decisions_m: np.ndarray, params: Params) -> np.ndarray:
    """(..., D, L) one headway per decision [m] -> (..., T, L) per step: each decision is held for
    ``params.control_interval_steps`` steps (the last one is cut at the horizon)."""
    d = np.asarray(decisions_m, dtype=float)
    D = num_decisions(params)
    if d.ndim < 2 or d.shape[-2] != D or d.shape[-1] != params.network.num_links:
        raise ValueError(f"decisions must have shape (..., D={D}, L={params.network.num_links}), "
                         f"got {d.shape}")
    per_step = np.repeat(d, params.control_interval_steps, axis=-2)
    return per_step[..., : params.horizon_steps, :]


def evaluate_schedules(params: Params, schedules_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Simulate N open-loop schedules in batched rollouts (``record_cells=False``).

    Args:
        schedules_m: (N, T, L) per-step schedules or (N, L) constant headways [m].

    Returns:
        (TTT [veh·h], density sum [veh/m · steps]), each (N,). Each value is summed exactly as
        :meth:`headway.dynamics.Rollout.summary` sums it, so a re-simulation reproduces it.
    """
    s = np.asarray(schedules_m, dtype=float)
    T, L = params.horizon_steps, params.network.num_links
    if s.ndim == 2:
        s = np.broadcast_to(s[:, None, :], (s.shape[0], T, L))
    if s.ndim != 3 or s.shape[1:] != (T, L):
        raise ValueError(f"schedules must have shape (N, T={T}, L={L}) or (N, L), got {s.shape}")
    N = s.shape[0]
    ttt = np.empty(N)
    dsum = np.empty(N)
    for lo in range(0, N, MAX_BATCH):
        chunk = np.ascontiguousarray(np.swapaxes(s[lo:lo + MAX_BATCH], 0, 1))  # (T, n, L)
        r = rollout(params, chunk, record_cells=False)
        for i in range(chunk.shape[1]):
            ttt[lo + i] = r.ttt_veh_s[:, i].sum() / 3600.0
            dsum[lo + i] = r.density_sum_vpm[:, i].sum()
    return ttt, dsum


# ---------------------------------------------------------------------------- evaluation


def improvement_pct(value: float, baseline: float) -> float:
    """Relative improvement of ``value`` over ``baseline`` [%]: 100 (baseline - value) / baseline;
    positive when ``value`` is lower (better). NaN if the baseline is 0."""
    if baseline == 0 or not math.isfinite(baseline):
        return float("nan")
    return 100.0 * (baseline - value) / baseline


@dataclass(frozen=True)
class Evaluation:
    """One controller's episode totals on a scenario, and its improvement over the baselines."""

    controller: str
    ttt_veh_h: float
    density_sum: float
    """Paper eq. 8 [veh/m · steps]."""
    vehicles_left: float
    """Vehicles still in the network or queued at the origins at the horizon [veh]."""
    improvement_vs_uniform_pct: float
    improvement_vs_minimum_pct: float

    def as_json(self) -> dict[str, Any]:
        """The ``headway evaluate --json`` object (non-finite numbers become null)."""
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "controller": self.controller,
            "ttt_veh_h": num(self.ttt_veh_h),
            "density_sum": num(self.density_sum),
            "improvement_vs_uniform_pct": num(self.improvement_vs_uniform_pct),
            "improvement_vs_minimum_pct": num(self.improvement_vs_minimum_pct),
        }


def evaluate_controllers(
    scenario_or_params: Scenario | Params,
    controllers: Sequence[str | Controller],
) -> list[Evaluation]:
    """Simulate each controller (a spec string or a :class:`Controller`) once on the scenario and
    compare its TTT with the uniform and minimum-headway baselines (always simulated)."""
    p = _as_params(scenario_or_params)
    ctrls = [controller_from_spec(c, p) if isinstance(c, str) else c for c in controllers]
    base = {}
    for ctrl in (UniformController(), MinimumController()):
        base[ctrl.name] = simulate(ctrl, p, record_cells=False).summary(0).ttt_veh_h
    rows = []
    for ctrl in ctrls:
        s = simulate(ctrl, p, record_cells=False).summary(0)
        rows.append(Evaluation(
            controller=ctrl.name,
            ttt_veh_h=s.ttt_veh_h,
            density_sum=s.density_sum,
            vehicles_left=s.vehicles_in_network + s.vehicles_queued,
            improvement_vs_uniform_pct=improvement_pct(s.ttt_veh_h, base["uniform"]),
            improvement_vs_minimum_pct=improvement_pct(s.ttt_veh_h, base["minimum"]),
        ))
    return rows


# ---------------------------------------------------------------------------- optimisers


@dataclass(frozen=True)
class HistoryRecord:
    """Progress of an optimiser after one batch of candidates (one CMA-ES generation).

    Attributes:
        evaluations: candidates simulated so far.
        best_value: best objective value so far (TTT [veh·h] or density sum).
        batch_best: best value in this batch.
        batch_median: median value in this batch.
        sigma: CMA-ES step size in the [-1, 1] parameter space (NaN outside CMA-ES).
        stage: ``start``, ``grid``, ``coordinate`` or ``cma-es``.
        restart: CMA-ES restart index (0 for the first run).
    """

    evaluations: int
    best_value: float
    batch_best: float
    batch_median: float
    sigma: float
    stage: str
    restart: int = 0


@dataclass(frozen=True, eq=False)
class OptimizeResult:
    """The best open-loop headway found, and how it was found.

    Attributes:
        method: ``"constant"`` (one headway per link) or ``"cma-es"`` (a schedule).
        objective: ``"ttt"`` or ``"density_sum"``.
        decisions_m: (D, L) AV headway per decision [m], already clipped to the link bounds;
            non-controllable links hold the human headway (the dynamics ignores them anyway).
        schedule_m: (T, L) the same per step [m] (what ``schedule.csv`` holds).
        value: objective value of the best (TTT [veh·h] or density sum [veh/m · steps]).
        ttt_veh_h, density_sum: both metrics of the best.
        start_value: objective value of the starting point.
        evaluations: simulations used (each one episode of the scenario).
        seconds: wall time [s].
        seed: random seed.
        history: progress, one record per batch.
        interrupted: stopped early by Ctrl-C (the best so far is kept).
        initial: for ``cma-es`` started from a best-constant search, that search's result.
    """

    method: str
    objective: str
    decisions_m: np.ndarray
    schedule_m: np.ndarray
    value: float
    ttt_veh_h: float
    density_sum: float
    start_value: float
    evaluations: int
    seconds: float
    seed: int
    history: tuple[HistoryRecord, ...] = field(default=())
    interrupted: bool = False
    initial: OptimizeResult | None = None

    @property
    def constant_m(self) -> np.ndarray:
        """(L,) the first decision: for ``method="constant"``, the headway of every step [m]."""
        return self.decisions_m[0]

    @property
    def evaluations_per_s(self) -> float:
        return self.evaluations / self.seconds if self.seconds > 0 else float("nan")


ProgressCallback = Callable[[HistoryRecord], None]


class _Search:
    """Book-keeping shared by the optimisers: the box, evaluations, best so far, history.

    A candidate is ``z`` in [-1, 1]^(D x n) over the n "free" links (controllable, with
    ``av_headway_max_m > av_headway_min_m``): headway = lo + (z + 1) / 2 (hi - lo).
    """

    def __init__(self, params: Params, n_decisions: int, objective: str,
                 progress: ProgressCallback | None) -> None:
        net = params.network
        self.params = params
        self.lo = np.asarray(net.link_av_headway_min_m, dtype=float)
        self.hi = np.asarray(net.link_av_headway_max_m, dtype=float)
        ctrl = np.asarray(net.link_controllable, dtype=bool)
        self.free = np.flatnonzero(ctrl & (self.hi > self.lo))
        # Fixed links: controllable with an empty range -> its bound; others -> human headway.
        self.base = np.where(ctrl, self.lo, net.link_human_headway_m).astype(float)
        self.D = n_decisions
        self.n = self.D * self.free.size
        self.objective = objective
        self.progress = progress
        self.evaluations = 0
        self.best_value = math.inf
        self.best_z: np.ndarray | None = None
        self.best_metrics = (math.nan, math.nan)
        self.history: list[HistoryRecord] = []

    def decisions(self, z: np.ndarray) -> np.ndarray:
        """(N, n) -> (N, D, L) headways [m]."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        z = np.clip(z.reshape(z.shape[0], self.D, self.free.size), -1.0, 1.0)
        out = np.broadcast_to(self.base, (z.shape[0], self.D, self.base.size)).copy()
        lo, hi = self.lo[self.free], self.hi[self.free]
        out[:, :, self.free] = lo + 0.5 * (z + 1.0) * (hi - lo)
        return out

    def per_step(self, decisions_m: np.ndarray) -> np.ndarray:
        """(N, D, L) -> (N, T, L): a single decision is held for the whole horizon."""
        if self.D == 1:
            T = self.params.horizon_steps
            return np.broadcast_to(decisions_m, (decisions_m.shape[0], T, decisions_m.shape[2]))
        return expand_decisions(decisions_m, self.params)

    def to_z(self, headway_m: np.ndarray) -> np.ndarray:
        """(L,) or (D, L) headways [m] -> (n,) parameters in [-1, 1] (clipped to the box)."""
        h = np.asarray(headway_m, dtype=float)
        if h.ndim == 2 and h.shape[0] == 1:
            h = h[0]
        if h.ndim == 1:
            h = np.broadcast_to(h, (self.D, h.size))
        if h.shape != (self.D, self.base.size):
            raise ValueError(f"initial headway must have shape (L,) or (D={self.D}, "
                             f"L={self.base.size}), got {h.shape}")
        lo, hi = self.lo[self.free], self.hi[self.free]
        z = 2.0 * (h[:, self.free] - lo) / (hi - lo) - 1.0
        return np.clip(z, -1.0, 1.0).reshape(-1)

    def evaluate(self, z: np.ndarray, stage: str, sigma: float = math.nan,
                 restart: int = 0) -> np.ndarray:
        """Simulate the candidates (one batched rollout); update the best; return the values."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        if z.shape[1] != self.n:
            raise ValueError(f"candidates must have {self.n} parameters, got {z.shape[1]}")
        sched = self.per_step(self.decisions(z))
        ttt, dsum = evaluate_schedules(self.params, sched)
        values = ttt if self.objective == "ttt" else dsum
        values = np.where(np.isfinite(values), values, math.inf)
        self.evaluations += z.shape[0]
        i = int(np.argmin(values))
        if values[i] < self.best_value:
            self.best_value = float(values[i])
            self.best_z = np.clip(z[i], -1.0, 1.0).copy()
            self.best_metrics = (float(ttt[i]), float(dsum[i]))
        rec = HistoryRecord(self.evaluations, self.best_value, float(values[i]),
                            float(np.median(values)), float(sigma), stage, restart)
        self.history.append(rec)
        if self.progress is not None:
            self.progress(rec)
        return values

    def result(self, method: str, start_value: float, t0: float, seed: int,
               interrupted: bool, initial: OptimizeResult | None = None) -> OptimizeResult:
        assert self.best_z is not None
        dec = self.decisions(self.best_z)[0]
        dec.setflags(write=False)
        sched = np.ascontiguousarray(self.per_step(dec[None])[0])
        sched.setflags(write=False)
        return OptimizeResult(
            method=method, objective=self.objective, decisions_m=dec, schedule_m=sched,
            value=self.best_value, ttt_veh_h=self.best_metrics[0],
            density_sum=self.best_metrics[1], start_value=start_value,
            evaluations=self.evaluations, seconds=time.perf_counter() - t0, seed=seed,
            history=tuple(self.history), interrupted=interrupted, initial=initial,
        )

    def cma(self, x0: np.ndarray, sigma0: float, budget: int, seed: int,
            popsize: int | None, max_restarts: int, diagonal: bool = False) -> None:
        """CMA-ES in [-1, 1]^n from ``x0`` until ``budget`` more evaluations are used; restarts
        (population doubled, IPOP) when CMA-ES stops early. Candidates are ``es.ask()``ed in
        the box (``cma``'s BoundTransform), each population is one batched rollout."""
        import cma  # imported here: only the optimisers need it

        if self.n < 2 or budget <= 0:  # cma does not do 1-D; the grid covers it
            return
        stop_at = self.evaluations + budget
        rng = np.random.default_rng(seed)
        lam = popsize
        mean = np.asarray(x0, dtype=float)
        for restart in range(max_restarts + 1):
            remaining = stop_at - self.evaluations
            if remaining <= 1:
                break
            opts: dict[str, Any] = {
                "bounds": [-1.0, 1.0],
                "randn": lambda *size: rng.standard_normal(size),
                "seed": np.nan,  # randomness only from rng above, not numpy's global state
                "verbose": -9,
                "verb_log": 0,
                "verb_disp": 0,
                "maxfevals": remaining,
                "tolflatfitness": 3,
            }
            if diagonal:  # separable CMA-ES: O(n) per sample, learns faster in high dimension
                opts["CMA_diagonal"] = True
            if lam is not None:
                opts["popsize"] = int(lam)
            es = cma.CMAEvolutionStrategy(mean, sigma0, opts)
            lam = int(es.popsize)
            while not es.stop() and self.evaluations < stop_at:
                X = np.asarray(es.ask())
                X = X[: max(stop_at - self.evaluations, 0)]
                if X.shape[0] < es.popsize:  # budget ends mid-generation: evaluate, don't tell
                    self.evaluate(X, "cma-es", es.sigma, restart)
                    break
                values = self.evaluate(X, "cma-es", es.sigma, restart)
                es.tell(list(X), values.tolist())
            if self.evaluations >= stop_at:
                break
            if all(r.batch_best == r.batch_median for r in self.history[-3:]):
                break  # flat objective: the headway does not matter here
            lam *= 2
            mean = self.best_z.copy() if self.best_z is not None else mean


def _check_common(budget: int, objective: str, seed: int) -> None:
    if isinstance(budget, bool) or not isinstance(budget, int | np.integer) or budget < 1:
        raise ValueError(f"budget must be a positive integer (evaluations), got {budget!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


class ConstantOptimizer:
    """The best constant AV headway per controllable link (one value per link for the episode).

    Method, within ``budget`` evaluations, each stage one batched rollout: (1) the uniform,
    minimum and maximum headways and a grid of ``grid_points`` common values (every link at the
    same fraction of its range); (2) coordinate sweeps: every single-link change to one of
    ``grid_points`` values, plus the combination of each link's best change, repeated while it
    improves; (3) CMA-ES over the n links in [-1, 1]^n, from the best, with what is left.
    The result is never worse than the uniform or the minimum headway (both are candidates).

    Args:
        budget: simulations allowed [evaluations], >= 3.
        objective: ``"ttt"`` (TTT [veh·h]) or ``"density_sum"`` (paper eq. 8).
        grid_points: values per link in the grid and the sweeps, >= 2.
        sigma0: initial CMA-ES step in [-1, 1] units.
        popsize: CMA-ES population (16: a batch big enough to amortise the rollout overhead).
        seed: random seed of CMA-ES.
    """

    def __init__(self, budget: int = 300, objective: Objective = "ttt", grid_points: int = 10,
                 sigma0: float = 0.2, popsize: int = 16, seed: int = 0) -> None:
        _check_common(budget, objective, seed)
        if budget < 3:
            raise ValueError(f"budget must be >= 3 (uniform, minimum, maximum), got {budget}")
        if not isinstance(grid_points, int) or grid_points < 2:
            raise ValueError(f"grid_points must be an integer >= 2, got {grid_points!r}")
        if not (isinstance(sigma0, int | float) and 0 < sigma0 <= 2):
            raise ValueError(f"sigma0 must be in (0, 2], got {sigma0!r}")
        if not isinstance(popsize, int) or popsize < 2:
            raise ValueError(f"popsize must be an integer >= 2, got {popsize!r}")
        self.budget = int(budget)
        self.objective = objective
        self.grid_points = grid_points
        self.popsize = popsize
        self.sigma0 = float(sigma0)
        self.seed = int(seed)

    def optimize(self, scenario_or_params: Scenario | Params,
                 progress: ProgressCallback | None = None) -> OptimizeResult:
        """Search; return the best constant (``result.constant_m``, [m]) with its metrics."""
        p = _as_params(scenario_or_params)
        t0 = time.perf_counter()
        s = _Search(p, 1, self.objective, progress)
        net = p.network
        n = s.free.size
        interrupted = False
        start_value = math.nan
        try:
            # (1) baselines and the common grid.
            starts = [s.to_z(net.link_human_headway_m), s.to_z(s.lo), s.to_z(s.hi)]
            grid = np.linspace(-1.0, 1.0, self.grid_points)
            cand = np.array(starts + [np.full(n, g) for g in grid])[: self.budget if n else 1]
            values = s.evaluate(cand, "grid")
            start_value = float(values[0])
            # (2) coordinate sweeps from the best.
            while n > 0 and s.evaluations < self.budget:
                z0 = s.best_z.copy()
                before = s.best_value
                trial, owner = [], []
                for j in range(n):
                    for g in grid:
                        if g != z0[j]:
                            z = z0.copy()
                            z[j] = g
                            trial.append(z)
                            owner.append(j)
                room = self.budget - s.evaluations
                trial_z = np.array(trial)[:room]
                owners = np.array(owner)[:room]
                vals = s.evaluate(trial_z, "coordinate")
                # Each link's best single change, all combined: one more candidate.
                if n > 1 and s.evaluations < self.budget:
                    combo = z0.copy()
                    for j in range(n):
                        mine = np.flatnonzero(owners == j)
                        if mine.size:
                            k = mine[int(np.argmin(vals[mine]))]
                            if vals[k] < before:
                                combo[j] = trial_z[k, j]
                    if not np.array_equal(combo, z0):
                        s.evaluate(combo[None], "coordinate")
                if s.best_value >= before:
                    break
            # (3) CMA-ES polish over the n links.
            if n >= 2 and s.evaluations < self.budget:
                s.cma(s.best_z, self.sigma0, self.budget - s.evaluations, self.seed,
                      self.popsize, 2)
        except KeyboardInterrupt:
            interrupted = True
            if s.best_z is None:
                raise
        return s.result("constant", start_value, t0, self.seed, interrupted)


class ScheduleOptimizer:
    """The best open-loop schedule by CMA-ES: one AV headway per controllable link per decision.

    Parameterisation: z in [-1, 1]^(D x n) (D decisions, n controllable links with a non-empty
    range), headway = lo + (z + 1) / 2 (hi - lo); ``cma``'s BoundTransform keeps every candidate
    in the box. The initial mean is the best constant per link (a :class:`ConstantOptimizer` run
    with ``constant_budget``, unless ``initial_m`` is given); the starting point is evaluated
    first, so the result is never worse than it. Each population is simulated in ONE batched
    rollout (``record_cells=False``). When CMA-ES stops before the budget it restarts from the
    best with a doubled population (IPOP), at most ``max_restarts`` times.

    Args:
        budget: schedule simulations allowed for CMA-ES [evaluations] (the best-constant
            search's are counted separately, in ``result.initial.evaluations``).
        objective: ``"ttt"`` (TTT [veh·h]) or ``"density_sum"`` (paper eq. 8).
        popsize: CMA-ES population (None: cma's default 4 + 3 ln(D n); 32 measured as good and
            cheap: a bigger batch amortises the per-step Python overhead of a rollout).
        sigma0: initial step in [-1, 1] units (0.25 = 12.5% of each link's range).
        diagonal: separable (diagonal-covariance) CMA-ES. With D n ~ 100-160 parameters and a
            few thousand evaluations a full covariance is never learnt; the diagonal variant
            reached better schedules on braess8-paper and costs 3x less per generation.
        constant_budget: evaluations of the best-constant search that gives the initial mean.
        max_restarts: CMA-ES restarts allowed.
        seed: random seed (CMA-ES sampling and the best-constant search).
    """

    def __init__(self, budget: int = 3000, objective: Objective = "ttt",
                 popsize: int | None = 32, sigma0: float = 0.25, diagonal: bool = True,
                 constant_budget: int = 300, max_restarts: int = 4, seed: int = 0) -> None:
        _check_common(budget, objective, seed)
        if popsize is not None and (not isinstance(popsize, int) or popsize < 2):
            raise ValueError(f"popsize must be an integer >= 2, got {popsize!r}")
        if not (isinstance(sigma0, int | float) and 0 < sigma0 <= 2):
            raise ValueError(f"sigma0 must be in (0, 2], got {sigma0!r}")
        if not isinstance(constant_budget, int) or constant_budget < 3:
            raise ValueError(f"constant_budget must be an integer >= 3, got {constant_budget!r}")
        if not isinstance(max_restarts, int) or max_restarts < 0:
            raise ValueError(f"max_restarts must be an integer >= 0, got {max_restarts!r}")
        self.budget = int(budget)
        self.objective = objective
        self.popsize = popsize
        self.sigma0 = float(sigma0)
        self.diagonal = bool(diagonal)
        self.constant_budget = constant_budget
        self.max_restarts = max_restarts
        self.seed = int(seed)

    def optimize(self, scenario_or_params: Scenario | Params,
                 initial_m: np.ndarray | None = None,
                 progress: ProgressCallback | None = None,
                 constant_progress: ProgressCallback | None = None) -> OptimizeResult:
        """Search; return the best schedule (``result.schedule_m`` (T, L) [m]) with its metrics.

        Args:
            initial_m: starting headways, (L,) constant or (D, L) per decision [m]; default the
                best constant per link.
            progress: called after each CMA-ES generation.
            constant_progress: called during the best-constant search.
        """
        p = _as_params(scenario_or_params)
        t0 = time.perf_counter()
        initial = None
        if initial_m is None:
            initial = ConstantOptimizer(self.constant_budget, self.objective,
                                        seed=self.seed).optimize(p, constant_progress)
            initial_m = initial.decisions_m
            t0 = time.perf_counter()
        stopped = initial is not None and initial.interrupted
        s = _Search(p, num_decisions(p), self.objective, progress)
        x0 = s.to_z(initial_m)
        interrupted = False
        start_value = math.nan
        try:
            start_value = float(s.evaluate(x0[None], "start")[0])
            if s.n >= 2 and self.budget > 1 and not stopped:
                s.cma(x0, self.sigma0, self.budget - 1, self.seed, self.popsize,
                      self.max_restarts, self.diagonal)
        except KeyboardInterrupt:
            interrupted = True
            if s.best_z is None:
                raise
        return s.result("cma-es", start_value, t0, self.seed, interrupted or stopped, initial)


# ---------------------------------------------------------------------------- plotting


def plot_convergence(result: OptimizeResult, path: Path | str,
                     references: dict[str, float] | None = None, title: str = "") -> None:
    """Best objective so far vs evaluations (one curve per stage), reference values dashed;
    written atomically as PNG. matplotlib is imported here (Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    offset = 0
    for res, label in ((result.initial, "best constant search"),
                       (result, "CMA-ES schedule" if result.method == "cma-es" else "best constant")):
        if res is None or not res.history:
            continue
        ev = np.array([offset] + [h.evaluations + offset for h in res.history])
        best = np.array([res.history[0].best_value] + [h.best_value for h in res.history])
        ax.step(ev, best, where="post", label=label)
        offset = int(ev[-1])
    styles = ["--", ":", "-."]
    for i, (name, value) in enumerate((references or {}).items()):
        if math.isfinite(value):
            ax.axhline(value, linestyle=styles[i % len(styles)], color=f"C{i + 2}",
                       label=f"{name} {value:.2f}")
    unit = "TTT [veh·h]" if result.objective == "ttt" else "density sum [veh/m·steps]"
    ax.set_xlabel("evaluations (simulated episodes)")
    ax.set_ylabel(f"best {unit}")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
