"""What REINFORCE (:mod:`learners.reinforce`) and PPO (:mod:`learners.ppo`) share: the agent and
the training loop.

- :func:`build_agent`: the Gaussian policy around the covariance network (optionally initialised
  from a supervised policy file) and the value module;
- :func:`run`: the training loop (the collector of :mod:`learners.ray_collect` on ``TrackEnv``
  with ``B`` environments, ``torchrl.objectives.value.GAE``, a per-algorithm update), with atomic
  checkpoints, ``--resume`` (exact with the local collector: episodes seeded per iteration),
  ``--ship`` (to update the config's shipped checkpoint), ``RunLog`` JSON/CSV and a
  learning-curve PNG; :func:`main`, the command line of both learners.

Re-exported here, so that one import serves the learners: :class:`PGConfig` and
:class:`PPOFields` (:mod:`learners.pg_config`); the critics :class:`ValueNet`,
:class:`DetectionValueNet` and :func:`critic_loss` (:mod:`learners.value_nets`); the masked
means and the ``detection`` credit's advantage (:mod:`learners.advantages`); the training and
held-out data, :func:`evaluate_policy` (AMOTA of the deterministic policy over whole sequences,
through :func:`trackenv.envs.functional.rollout_tracks`, or of the constant / oracle
covariance), :func:`subset` and :func:`save_pg_policy` (:mod:`learners.sets`, shared with the
supervised learner).

Reward: the env's ``-`` mean tracking error of each frame (:func:`trackenv.envs.functional.step`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torchrl.objectives.value import GAE

from learners.advantages import detection_advantage, masked_mean, masked_standardise
from learners.checks import check_count
from learners.common import (
    add_learner_arguments,
    learner_overrides,
    log_warnings,
    progress,
    reseed_iteration,
    set_fields,
    ship_policy,
)
from learners.pg_config import PGConfig, PGDataConfig, PPOFields, check_optimisation
from learners.ray_collect import make_collector
from learners.runs import IterationRun
from learners.sets import (
    EvalSet,
    evaluate_policy,
    load_sets,
    subset,
    track_policy,
)
from learners.sets import save_policy_file as save_pg_policy
from learners.value_nets import (
    DetectionValueNet,
    ValueNet,
    critic_loss,
    detection_value_module,
    value_module,
)
from trackenv.config_io import load_config, to_dict
from trackenv.policy.covariance_network import (
    CovarianceNet,
    gaussian_policy,
    load_policy,
    stored_action_scale,
)

__all__ = [
    "PGDataConfig",
    "PPOFields",
    "check_optimisation",
    "PGConfig",
    "EvalSet",
    "subset",
    "load_sets",
    "ValueNet",
    "value_module",
    "DetectionValueNet",
    "detection_value_module",
    "detection_advantage",
    "critic_loss",
    "masked_mean",
    "masked_standardise",
    "build_agent",
    "track_policy",
    "evaluate_policy",
    "save_pg_policy",
    "run",
    "main",
]

UpdateFn = Callable[..., dict]


def build_agent(config: PGConfig):
    """``(net, actor, value, action_scale)``: the covariance network (from ``init_policy`` or
    fresh with ``config.net``; ``log_std = log(init_std)``), its Gaussian policy, the value
    module, and the action scale the network goes with."""
    action_scale = config.action_scale
    if config.init_policy:
        net = load_policy(config.init_policy)
        action_scale = stored_action_scale(config.init_policy, action_scale)
    else:
        net = CovarianceNet(config.net)
    with torch.no_grad():
        net.log_std.fill_(math.log(config.init_std))
    per_detection = config.credit == "detection"
    actor = gaussian_policy(net, distribution=config.distribution, per_detection=per_detection)
    if per_detection:
        value = detection_value_module(DetectionValueNet(config.value_hidden,
                                                         num_cavs=net.config.num_cavs))
    else:
        value = value_module(ValueNet(config.value_hidden, time_scale=config.time_scale))
    return net, actor, value, action_scale


# ----------------------------------------------------------------------------------- loop


def run(config: PGConfig, update: UpdateFn, *, resume: bool = False, iterations: int | None = None,
        data=None, log=print, ship: bool = False) -> dict:
    """Train with ``update(batch, actor=, value=, net=, optimizer=, config=) -> stats`` (the
    batch of shape ``(B, frames_per_env)`` already carries ``advantage``/``value_target``).

    Writes ``out_dir/{last.pt, best_policy.pt, log.json, log.csv, curve.png}``, copies the best
    held-out policy to ``config.checkpoint`` if set and ``ship``. ``data``: ``(train_data,
    val_set)``.
    """
    n_iter = config.iterations if iterations is None else check_count("iterations", iterations)
    torch.set_num_threads(config.threads)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    train_data, val = data if data is not None else load_sets(config.data)[:2]
    torch.manual_seed(config.seed)
    net, actor, value, action_scale = build_agent(config)
    env_cfg = config.env_config(action_scale)
    gae = GAE(gamma=config.gamma, lmbda=1.0 if config.algorithm == "reinforce" else config.lmbda,
              value_network=value, average_gae=False)
    identity = {"learner": config.algorithm, "network": to_dict(net.config),
                "credit": config.credit}
    state = IterationRun(config, out, net=net, value=value, identity=identity, resume=resume,
                         log=log)
    if state.first == 1 and not state.runlog.records and val is not None:
        m = evaluate_policy(val, net, config=env_cfg, protocol=config.protocol)
        state.runlog.append({"iteration": 0, "env_steps": 0, "val_amota": float(m["AMOTA"]),
                             "val_recall": float(m["Recall"]), "seconds": 0.0,
                             "val_warnings": log_warnings(m, log, "held-out, iteration 0")})
        state.best = {"iteration": 0, "amota": float(m["AMOTA"])}
        save_pg_policy(out / "best_policy.pt", net, action_scale=action_scale,
                       extra={"iteration": 0})
        log(f"iteration 0 (initial policy): val AMOTA {100 * m['AMOTA']:.2f} %")
    remaining = n_iter - state.first + 1
    if remaining > 0:
        collector, env = make_collector(config, actor, train_data, env_cfg, first=state.first,
                                        iterations=remaining)
        bar = progress(range(remaining), desc=config.algorithm, enabled=config.progress)
        it = iter(bar)
        t0 = time.perf_counter()
        reseed_iteration(env, config.seed, state.first,
                         rng=state.payload and state.payload["rng"])
        for i, batch in zip(range(state.first, n_iter + 1), collector, strict=False):
            net.train()
            if config.credit == "detection":
                detection_advantage(batch, value)
            else:
                with torch.no_grad():
                    gae(batch)
            stats = update(batch, actor=actor, value=value, net=net, optimizer=state.optimizer,
                           config=config)
            state.env_steps += batch.numel()
            rec = {"iteration": i, "env_steps": state.env_steps,
                   "mean_reward": float(batch["next", "reward"].mean()),
                   "std": float(net.log_std.detach().exp().mean()), **stats}
            if val is not None and (i % config.eval_every == 0 or i == n_iter):
                m = evaluate_policy(val, net, config=env_cfg, protocol=config.protocol)
                rec.update(val_amota=float(m["AMOTA"]), val_recall=float(m["Recall"]),
                           val_warnings=log_warnings(m, log, f"held-out, iteration {i}"))
                if rec["val_amota"] > state.best["amota"]:
                    state.best = {"iteration": i, "amota": rec["val_amota"]}
                    save_pg_policy(out / "best_policy.pt", net, action_scale=action_scale,
                                   extra={"iteration": i})
            state.wall += time.perf_counter() - t0
            t0 = time.perf_counter()
            rec["seconds"] = state.wall
            state.end_iteration(i, rec, title=f"{config.algorithm} ({config.data.source})",
                                panels=(("mean_reward",), ("val_amota",), ("std",))
                                + ((("kl_approx", "clip_fraction"),) if "kl_approx" in rec
                                   else ()))
            log(f"iteration {i}: reward {rec['mean_reward']:.4f}, std {rec['std']:.3f}"
                + (f", val AMOTA {100 * rec['val_amota']:.2f} %" if "val_amota" in rec else ""))
            next(it, None)
            reseed_iteration(env, config.seed, i + 1)
        collector.shutdown()
        if hasattr(bar, "close"):
            bar.close()
    state.runlog.close()
    ship_policy(out / "best_policy.pt", config.checkpoint, ship=ship, log=log,
                extra={"env_steps": state.env_steps, "wall_seconds": state.wall})
    return state.summary()


def main(argv, update: UpdateFn, algorithm: str) -> int:
    parser = argparse.ArgumentParser(prog=f"python -m learners.{algorithm}")
    add_learner_arguments(parser, "PGConfig")
    parser.add_argument("--iterations", type=int, default=None, help="override iterations")
    parser.add_argument("--init-policy", default=None, help="override init_policy")
    args = parser.parse_args(argv)
    try:
        config = set_fields(load_config(args.config, PGConfig), args.set)
        changes = {"algorithm": algorithm, **learner_overrides(args)}
        if args.init_policy is not None:
            changes["init_policy"] = args.init_policy
        config = dataclasses.replace(config, **changes)
        summary = run(config, update, resume=args.resume, iterations=args.iterations,
                      ship=args.ship)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"best iteration {summary['best']['iteration']}: val AMOTA "
          f"{100 * summary['best']['amota']:.2f} %; {summary['env_steps']} env steps, "
          f"{summary['wall']:.0f} s; outputs in {summary['out_dir']}")
    return 0
