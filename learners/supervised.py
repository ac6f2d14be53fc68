"""Supervised learning of the covariance network through the env's own differentiable step.

The network's action ``a = tanh(z)`` per detection goes, with gradients on, into
:func:`trackenv.envs.functional.step` (the functional env that ``TrackEnv._step`` calls, and through
it :func:`trackenv.tracker.step` with every :class:`~trackenv.tracker.TrackerConfig` option): the
tracker gets DMSTrack's residual ``s = action_scale * a``, ``d = (sqrt(diag(P0_def)) + s)^2``
(clamped), ``P0 = diag(d)``, ``R = diag(d[:7])``. The loss IS the env's reward, term for term.

Episodes: every training sequence is cut into segments of ``segment_frames`` frames at a random
offset each epoch (each segment a fresh tracker, :func:`trackenv.envs.functional.reset`);
``batch_segments`` of them step together as the env's ``B`` environments. Each segment is tracked in
windows of ``window`` frames (truncated BPTT: the state is detached between windows, not reset). The
loss of one window ``w`` over the environments ``b`` and its steps ``t``::

    L_w = -(sum_{b, t in w} r_{b,t}) / N_w,   r_{b,t} = -sum_pairs e / max(pairs_{b,t}, 1)

with ``r`` the env's reward (:func:`trackenv.tracker.tracking_loss`: ground truth paired
greedily with the tracks alive before the frame's deaths, ``e = || gt - track ||_2``) and
``N_w`` the number of env steps of the window (environments still inside their segment, times
frames): the mean per-frame error of the window's env steps. DMSTrack's objective is instead
``sum_{b, t in w} sum_pairs e / sum_{b, t in w} pairs_{b,t}`` (the pairs of the whole window
weigh equally, so crowded frames weigh more; after the frame's deaths): see
``docs/supervised.md``. A window without any pair gives no optimiser step.

Evaluation (held-out AMOTA, the epoch choice) tracks whole sequences through
:func:`trackenv.envs.functional.rollout_tracks` with the deterministic policy
(:func:`trackenv.policy.covariance_network.covariance_module`); the test split is only ever
reported.

Usage::

    python -m learners.supervised --config configs/supervised_v2v4real.yaml [--resume]

Modules: the configuration and data (:mod:`learners.supervised_config`), one epoch
(:mod:`learners.supervised_epoch`), the ``nll`` loss (:mod:`learners.supervised_nll`), the
report (:mod:`learners.supervised_report`); this module runs the epochs (validation, epoch
choice, checkpoints, ``--resume``, ``--ship``) and the command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import torch

from learners.checks import check_count
from learners.common import (
    RunLog,
    add_learner_arguments,
    atomic_write_text,
    learner_overrides,
    log_warnings,
    make_logger,
    plot_learning_curve,
    resume_checkpoint,
    save_checkpoint,
    set_fields,
    ship_policy,
)
from learners.sets import EvalSet, evaluate_policy, save_policy_file
from learners.supervised_config import LOSSES, SELECT, SupervisedConfig, load_data
from learners.supervised_epoch import epoch_episodes, packed_policy, segments, train_epoch
from learners.supervised_nll import detection_pool, freeze_velocity, nll_epoch
from learners.supervised_report import print_report, report
from trackenv.config_io import load_config, to_dict
from trackenv.policy.covariance_network import CovarianceNet

__all__ = [
    "SupervisedConfig",
    "SELECT",
    "LOSSES",
    "load_data",
    "segments",
    "epoch_episodes",
    "packed_policy",
    "train_epoch",
    "train",
    "report",
    "main",
]


def _score(metrics: dict, select: str) -> tuple[float, float]:
    if select == "amota":
        return float(metrics["AMOTA"]), float(metrics["Recall"])
    return float(metrics["Recall"]), float(metrics["AMOTA"])


def _val_record(metrics: dict) -> dict:
    keys = ("AMOTA", "AMOTP", "sAMOTA", "MOTA", "MOTP", "Recall", "TP", "FP", "FN", "IDS",
            "num_recall_points")
    return {f"val_{k.lower()}": (metrics[k] if k in metrics else float("nan")) for k in keys}


def _save_epoch_policy(out: Path, name: str, net, config: SupervisedConfig, epoch: int) -> None:
    save_policy_file(out / name, net, action_scale=config.action_scale,
                     extra={"epoch": epoch, "blank_inputs": list(config.blank_inputs)})


def _first_record(val, env, config: SupervisedConfig, out: Path, net, log) -> tuple[dict, dict]:
    """Epoch 0: the constant covariance on the validation set; ``(record, best)``."""
    metrics = (evaluate_policy(val, None, config=env, protocol=config.protocol)
               if val is not None else {})
    rec = {"epoch": 0, "train_loss": float("nan"), **_val_record(metrics), "seconds": 0.0,
           "val_warnings": log_warnings(metrics, log, "held-out, epoch 0")}
    best = {"epoch": 0, "score": (-math.inf, -math.inf), "metrics": {}}
    if metrics:
        best = {"epoch": 0, "score": _score(metrics, config.select), "metrics": metrics}
        save_policy_file(out / "best_policy.pt", net, action_scale=config.action_scale)
    log(f"epoch 0 (constant covariance): val AMOTA {100 * rec['val_amota']:.2f} %, recall "
        f"{100 * rec['val_recall']:.2f} %")
    return rec, best


def _identity(config: SupervisedConfig) -> tuple[dict, dict]:
    """What a resumed ``last.pt`` must match (learner, network) and the settings it reports
    when they changed (:func:`learners.common.load_checkpoint`)."""
    return ({"learner": "supervised", "network": to_dict(config.net)},
            {"lr": config.lr, "seed": config.seed})


def _resume(out: Path, net, optimizer, config: SupervisedConfig, log, logger
            ) -> tuple[RunLog | None, dict | None, int]:
    """``(runlog, best, first epoch)`` from ``out/last.pt`` (:func:`learners.common.
    resume_checkpoint`); ``(None, None, 1)`` when there is none yet."""
    identity, settings = _identity(config)
    payload = resume_checkpoint(out, resume=True, modules={"net": net},
                                optimizers={"adam": optimizer}, identity=identity,
                                settings=settings)
    if payload is None:
        return None, None, 1
    log(f"resumed after epoch {payload['epoch']}")
    return (RunLog(out / "log", payload["history"], logger=logger), payload["extra"]["best"],
            payload["epoch"] + 1)


def _validate(rec: dict, best: dict, val: EvalSet, env, net, config: SupervisedConfig,
              out: Path, log) -> dict:
    """Validation metrics of the epoch into ``rec`` (its warnings logged), its policy file, and
    the new ``best`` (its policy copied to ``best_policy.pt`` when it beats ``best``)."""
    epoch, t0 = rec["epoch"], time.perf_counter()
    metrics = evaluate_policy(val, net, config=env, protocol=config.protocol,
                              blank=config.blank_inputs)
    rec.update(_val_record(metrics), val_seconds=time.perf_counter() - t0,
               val_warnings=log_warnings(metrics, log, f"held-out, epoch {epoch}"))
    _save_epoch_policy(out, f"policies/epoch{epoch:03d}.pt", net, config, epoch)
    score = _score(metrics, config.select)
    if score > tuple(best["score"]):
        best = {"epoch": epoch, "score": score, "metrics": metrics}
        _save_epoch_policy(out, "best_policy.pt", net, config, epoch)
    return best


def train(config: SupervisedConfig, *, resume: bool = False, epochs: int | None = None,
          data=None, log=print, ship: bool = False) -> dict:
    """Train (or resume) and write ``out_dir/{last.pt, best_policy.pt, policies/, log.json,
    log.csv, curve.png}``; copies the best policy to ``config.checkpoint`` if set and ``ship``.
    Returns a summary with the best epoch and its validation metrics. ``data``: ``(train, val,
    test)`` :class:`learners.sets.EvalSet` (val may be None) to skip loading."""
    last = config.epochs if epochs is None else check_count("epochs", epochs)
    torch.set_num_threads(config.threads)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    train_set, val, _ = data if data is not None else load_data(config)
    env = config.env_config()
    train_data = train_set.data.to(env.torch_dtype)
    torch.manual_seed(config.seed)
    net = CovarianceNet(config.net)
    if not config.learn_velocity:
        freeze_velocity(net)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr,
                                 weight_decay=config.weight_decay)
    logger = make_logger(config.logger, out)
    runlog, best, first = (_resume(out, net, optimizer, config, log, logger) if resume
                           else (None, None, 1))
    identity, settings = _identity(config)
    if runlog is None:
        runlog = RunLog(out / "log", logger=logger)
        rec, best = _first_record(val, env, config, out, net, log)
        runlog.append(rec)
    pool = (detection_pool(train_set, env, gate=config.gate) if config.loss == "nll" else None)
    for epoch in range(first, last + 1):
        if pool is not None:
            stats = nll_epoch(net, optimizer, pool, config, epoch=epoch, env=env)
        else:
            stats = train_epoch(net, optimizer, train_data, config, epoch=epoch, env=env)
        net.eval()
        rec = {"epoch": epoch, **stats}
        if val is not None:
            best = _validate(rec, best, val, env, net, config, out, log)
        runlog.append(rec)
        save_checkpoint(out / "last.pt", epoch=epoch, modules={"net": net},
                        optimizers={"adam": optimizer}, history=runlog.records,
                        extra={"best": best, "config": to_dict(config)}, identity=identity,
                        settings=settings)
        plot_learning_curve(runlog.records, out / "curve.png",
                            panels=(("train_loss",), ("val_amota",), ("val_recall",)),
                            title=f"supervised covariance ({config.data.source})")
        log(f"epoch {epoch}: loss {stats['train_loss']:.4f} ({stats['seconds']:.0f} s, "
            f"{stats['updates']} steps), val AMOTA {100 * rec.get('val_amota', float('nan')):.2f}"
            f" %, recall {100 * rec.get('val_recall', float('nan')):.2f} % (best epoch"
            f" {best['epoch']})")
    runlog.close()
    ship_policy(out / "best_policy.pt", config.checkpoint, ship=ship, log=log)
    return {"best_epoch": best["epoch"], "best_val": best["metrics"], "out_dir": str(out),
            "history": runlog.records}


def _override(config: SupervisedConfig, args) -> SupervisedConfig:
    changes = learner_overrides(args)
    return dataclasses.replace(config, **changes) if changes else config


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m learners.supervised", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_learner_arguments(parser, "SupervisedConfig")
    parser.add_argument("--epochs", type=int, default=None, help="override config.epochs")
    parser.add_argument("--report", metavar="POLICY", default=None,
                        help="no training: evaluate POLICY (and the constant/oracle covariance) "
                             "on the reported test split, write out_dir/report.json")
    args = parser.parse_args(argv)
    try:
        config = _override(set_fields(load_config(args.config, SupervisedConfig), args.set),
                           args)
        torch.set_num_threads(config.threads)
        if args.report is not None:
            rows = report(config, args.report)
            atomic_write_text(Path(config.out_dir) / "report.json",
                              json.dumps(rows, indent=1, default=float) + "\n")
            print_report(rows)
            return 0
        summary = train(config, resume=args.resume, epochs=args.epochs, ship=args.ship)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    val = summary["best_val"]
    print(f"best epoch {summary['best_epoch']}: val AMOTA "
          f"{100 * val.get('AMOTA', float('nan')):.2f} %, recall"
          f" {100 * val.get('Recall', float('nan')):.2f} %;"
          f" outputs in {summary['out_dir']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
