"""The twin policy gradient (``headway train --algo twin``, docs/control-twin.md "The twin policy
gradient"): a policy trained by the exact gradient of total travel time (paper eq. 8's TTT
cost) through the differentiable twin of the dynamics (:mod:`headway.twin`), not by sampled
returns.

A warm start comes first (``TwinHyperParams.schedule_iterations`` > 0): the open-loop gradient
optimiser (:class:`headway.control.gradient.GradientOptimizer`, from the minimum headway) finds
a schedule, which is written to ``warm_start_schedule.csv``; the schedule is played once,
keeping the observations the policy would see, and the policy's mean action is fitted to the
schedule's actions on them (least squares, full-batch Adam). So the policy gradient starts from
a policy that plays about the bound's schedule, not from the minimum headway: the open-loop
optimiser finds where and when headways pay, which one nominal episode per step of the policy
gradient alone finds slowly (docs/control-twin.md, "The twin policy gradient").

A shared policy then gets an open-loop base (``TwinHyperParams.open_loop_base``,
:class:`headway.rl.policy.OpenLoopBase`): an offset per agent and decision, started at what the
fit left out (the schedule's action minus the fitted network's, along the schedule's episode),
so the first policy plays the schedule itself. The base is trained by the same gradient (each
offset's gradient is ∂TTT/∂action of its agent and decision, exactly: the open-loop
optimiser's), and acts only on the training network; elsewhere the network alone acts
(docs/control-twin.md, "The open-loop base").

One gradient step:

1. play the deterministic policy for one nominal episode through the same batched code path
   as the environments and the run's evaluation (:func:`headway.rl.episodes.evaluate_policy`),
   keeping every decision's observations O_k and the headways it applied, β_k = clip(π_θ(O_k));
2. the twin gives TTT of that schedule and its gradient ∂TTT/∂β_k for every decision k and
   controlled link [veh·h/m] (its TTT is the compiled kernel's to rounding: the contract of
   docs/model.md, checked here at every step);
3. the policy's loss is Σ_k ∂TTT/∂β_k · β(π_θ(O_k)) with the observations held fixed, whose
   gradient in θ is the chain rule of TTT through the actions; Adam takes one step (and one on
   the open-loop base, if any). A clipped action passes no gradient that would push it further
   outside [-1, 1].

Holding the observations fixed leaves out how a changed headway changes later observations
(the full closed-loop gradient would also differentiate the observation function through the
twin's state): the step is exact for the open-loop schedule the policy played, and the policy
learns which observations call for which headway. The TTT of every step's episode is the
policy's evaluation on the nominal day (``eval.csv``), so ``best_model.zip`` is the best
policy the run passed through; with days the validation days choose it, as for SB3 runs.

The policy is an SB3 PPO policy (the same network, saved in the one policy format of
:mod:`headway.rl.policy`); the run folder, checkpoints, exact resume and Ctrl-C are the
SB3 runs' (:mod:`headway.rl.run`). torch and JAX are imported only here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from headway.control.evaluation import expand_decisions
from headway.control.gradient import decision_gradient
from headway.core.files import atomic_write_text
from headway.core.simulation.schedule import schedule_to_csv
from headway.envs.spaces import headway_to_action, layout
from headway.rl.episodes import EvalResult, evaluate_policy
from headway.viz import text

__all__ = ["BaseLearner", "TwinStep", "learn_by_twin", "twin_step", "warm_start"]

# ``run`` below is the training session, :class:`headway.rl.run._Run` (typed Any: this module is
# imported by it).

#: Largest relative difference between the twin's TTT and the compiled kernel's accepted in a
#: step (the contract is 1e-6; the measured difference is about 1e-15).
CONTRACT_RTOL = 1e-6


@dataclass(frozen=True)
class TwinStep:
    """One gradient step's bookkeeping.

    Attributes:
        episode: the deterministic episode the policy played before the step (kernel).
        twin_ttt_veh_h: the twin's TTT of the same schedule [veh·h].
        grad_norm_veh_h: the L1 norm of ∂TTT/∂action over decisions and agents [veh·h per
            unit of action, the range of [-1, 1] being the headway bounds].
    """

    episode: EvalResult
    twin_ttt_veh_h: float
    grad_norm_veh_h: float


@dataclass
class BaseLearner:
    """An open-loop base being trained: its offsets and their Adam state (Kingma & Ba's
    defaults, β1 0.9, β2 0.999, ε 1e-8). Mutable; a run's snapshots keep a deep copy, so a
    resumed run goes on from the same Adam state.

    Attributes:
        agent_ids: (A,) the agents, in order.
        time_left_fraction: (D,) each decision's ``(T - t) / T`` [-].
        action: (D, A) offsets [action units].
        network_sha256: :func:`headway.rl.policy.network_digest` of the training network.
    """

    agent_ids: tuple[str, ...]
    time_left_fraction: np.ndarray
    action: np.ndarray
    network_sha256: str
    first_moment: np.ndarray | None = None
    second_moment: np.ndarray | None = None
    steps: int = 0

    def base(self) -> Any:
        """The offsets as a policy's :class:`headway.rl.policy.OpenLoopBase` (a copy)."""
        from headway.rl.policy import OpenLoopBase

        return OpenLoopBase(self.agent_ids, self.time_left_fraction.copy(), self.action.copy(),
                            self.network_sha256)

    def step(self, grad: np.ndarray, learning_rate: float) -> None:
        """One Adam step down ``grad`` (D, A) [veh·h per action unit]."""
        g = np.asarray(grad, dtype=float)
        if self.first_moment is None or self.second_moment is None:
            self.first_moment, self.second_moment = np.zeros_like(g), np.zeros_like(g)
        self.steps += 1
        self.first_moment = 0.9 * self.first_moment + 0.1 * g
        self.second_moment = 0.999 * self.second_moment + 0.001 * g * g
        m_hat = self.first_moment / (1.0 - 0.9 ** self.steps)
        v_hat = self.second_moment / (1.0 - 0.999 ** self.steps)
        self.action = self.action - learning_rate * m_hat / (np.sqrt(v_hat) + 1e-8)


def _mean_actions(policy: Any, obs: np.ndarray) -> Any:
    """The policy's mean action (before the clip) of stacked observations, with its graph."""
    import torch

    obs_t = torch.as_tensor(obs, dtype=torch.float32)
    return policy.get_distribution(obs_t).distribution.mean


def twin_step(run: Any, twin: Any,
              before_step: Callable[[EvalResult], None] | None = None) -> TwinStep:
    """Play the policy, differentiate TTT through the twin, take one Adam step (module doc).
    Returns the episode played before the step; ``before_step(episode)`` is called while the
    policy is still the one that played it."""
    import torch

    p, cfg = run.params, run.cfg
    policy = run.model.policy
    learned = run.policy()
    seen: list[np.ndarray] = []

    def act(obs: np.ndarray) -> np.ndarray:
        seen.append(np.array(obs, dtype=np.float32))
        return learned.act(obs)

    episode = evaluate_policy(act, p, cfg.env, cfg.policy)
    schedule = expand_decisions(episode.headway_m[None], p)  # (1, T, L) [m]
    value, grad = twin.ttt_and_grad(schedule)
    twin_ttt = float(np.asarray(value)[0])
    if abs(twin_ttt - episode.ttt_veh_h) > CONTRACT_RTOL * abs(episode.ttt_veh_h):
        raise RuntimeError(
            f"the twin's TTT {twin_ttt:.6f} veh·h differs from the kernel's "
            f"{episode.ttt_veh_h:.6f} of the same schedule: the twin and the kernel disagree "
            "(a bug: please report it)")
    lay = layout(p, cfg.env)
    g_head = decision_gradient(np.asarray(grad), p)[0][:, lay.controlled]  # (D, A) [veh·h/m]
    g_act = g_head * (lay.hi_m - lay.lo_m) / 2.0  # the action's affine map to the bounds
    obs = np.stack(seen)  # (D, A, F) shared, (D, 1, n_obs) central
    obs = obs.reshape(-1, obs.shape[-1])
    mean = _mean_actions(policy, learned.normalizer(obs) if learned.normalizer else obs)
    mean = mean.reshape(g_act.shape)
    a = mean.detach().numpy()
    if run.twin_base is not None:  # the action played is the network's plus the base's
        a = a + learned.base.offsets(np.stack(seen).reshape(-1, obs.shape[-1])).reshape(a.shape)
    # A clipped action holds its bound: no gradient that pushes it further out.
    live = (np.abs(a) < 1.0) | ((a >= 1.0) & (g_act > 0)) | ((a <= -1.0) & (g_act < 0))
    g_act = np.where(live, g_act, 0.0)
    if before_step is not None:
        before_step(episode)
    hp = cfg.training.params
    frac = min(int(run.model.num_timesteps) / max(cfg.timesteps, 1), 1.0)
    decay = 1.0 - frac if hp.lr_schedule == "linear" else 1.0
    rate = hp.learning_rate * decay
    for group in policy.optimizer.param_groups:
        group["lr"] = rate
    policy.set_training_mode(True)
    policy.optimizer.zero_grad()
    loss = (mean * torch.as_tensor(g_act, dtype=mean.dtype)).sum()
    loss.backward()
    policy.optimizer.step()
    policy.set_training_mode(False)
    if run.twin_base is not None:
        run.twin_base.step(g_act, hp.base_learning_rate * decay)
    return TwinStep(episode, twin_ttt, float(np.abs(g_act).sum()))


def warm_start(run: Any, twin: Any) -> bool:
    """The warm start of the module doc; records its figures in ``run.twin_warm_start``.
    Returns False if a stop request (Ctrl-C) came first."""
    import torch

    from headway.control.gradient import GradientOptimizer

    hp = run.cfg.training.params
    p, cfg = run.params, run.cfg
    n_iter = int(getattr(hp, "schedule_iterations", 0))
    if n_iter == 0:
        return True
    bar = text.StepProgress("train twin: open-loop schedule", "iterations",
                            show_after_s=0.0 if run.progress_on else math.inf)

    def progress(record: Any) -> None:
        if run.should_stop():
            raise KeyboardInterrupt  # the optimiser's own Ctrl-C path: it keeps its best
        bar.status = f"best {record.best_value:,.2f} veh·h"
        bar(record.evaluations, n_iter)

    with bar:
        found = GradientOptimizer(iterations=n_iter, starts=("minimum",)).optimize(
            p, progress=progress, twin=twin)
    if found.interrupted:
        return False
    atomic_write_text(run.dir / "warm_start_schedule.csv", schedule_to_csv(found.schedule_m, p))
    target = headway_to_action(np.asarray(found.decisions_m), p, cfg.env)  # (D, A)
    seen: list[np.ndarray] = []

    def replay(obs: np.ndarray) -> np.ndarray:
        k = len(seen)
        seen.append(np.array(obs, dtype=np.float32))
        return target[k] if cfg.policy == "shared" else target[k][None]

    evaluate_policy(replay, p, cfg.env, cfg.policy)
    policy = run.model.policy
    actor = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]
    fit = torch.optim.Adam(actor, lr=float(getattr(hp, "imitation_learning_rate", 1e-3)))
    obs = np.stack(seen).reshape(-1, seen[0].shape[-1])
    learned = run.policy()
    obs_in = learned.normalizer(obs) if learned.normalizer else obs
    y = torch.as_tensor(target, dtype=torch.float32)
    policy.set_training_mode(True)
    for _ in range(int(getattr(hp, "imitation_steps", 0))):
        fit.zero_grad()
        loss = ((_mean_actions(policy, obs_in).reshape(y.shape) - y) ** 2).mean()
        loss.backward()
        fit.step()
    policy.set_training_mode(False)
    with torch.no_grad():  # the fit's final error, in squared action units
        fitted = _mean_actions(policy, obs_in).reshape(y.shape)
        mse = float(((fitted - y) ** 2).mean())
    with_base = bool(getattr(hp, "open_loop_base", False)) and cfg.policy == "shared"
    if with_base:  # what the fit left out: the first policy plays the schedule itself
        from headway.envs.agents import AGENT_FEATURES, agent_layout
        from headway.rl.policy import network_digest

        column = AGENT_FEATURES.index("time_left_fraction")
        run.twin_base = BaseLearner(
            agent_layout(p, cfg.env).agent_ids,
            np.array([float(o[0, column]) for o in seen]),
            np.asarray(target, dtype=float) - fitted.numpy().astype(float), network_digest(p))
    run.twin_warm_start = {
        "schedule_iterations": n_iter, "schedule_ttt_veh_h": found.ttt_veh_h,
        "schedule_seconds": found.seconds, "imitation_mse": mse,
        "imitation_target_variance": float(y.var()), "open_loop_base": with_base,
    }
    return True


def learn_by_twin(run: Any) -> None:
    """Gradient steps until the run's ``timesteps`` (one step counts one nominal episode's
    decisions, :func:`headway.rl.config.twin_steps_per_iteration`) or a stop request; the run's
    evaluation, snapshots and checkpoints at every step boundary."""
    from headway.rl.config import twin_steps_per_iteration
    from headway.twin import make_twin

    cfg, model = run.cfg, run.model
    per_step = twin_steps_per_iteration(run.params, cfg.env, cfg.policy)  # no recompile
    twin = make_twin(run.params)
    if not run.twin_warm_start and not warm_start(run, twin):
        return
    nominal = run.validation == [None]
    while int(model.num_timesteps) < cfg.timesteps and not run.should_stop():
        steps = int(model.num_timesteps)
        due = cfg.eval_freq > 0 and (run.last_eval < 0 or steps - run.last_eval >= cfg.eval_freq)
        if due and not nominal:
            run.evaluate()  # on the validation days, before the step changes the policy
        # The episode a step plays is the nominal day's evaluation of the policy before the step.
        twin_step(run, twin, run.evaluate if due and nominal else None)
        model.num_timesteps = steps + per_step
        run.snapshot = run.take_snapshot()
        if cfg.checkpoint_freq > 0 and model.num_timesteps - run.last_ckpt >= cfg.checkpoint_freq:
            run.write_checkpoint(run.snapshot)
        run.on_step()
