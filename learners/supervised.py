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
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from learners.checks import check_count, check_numbers
from learners.common import (
    RunLog,
    add_learner_arguments,
    atomic_write_text,
    check_logger,
    learner_overrides,
    log_warnings,
    make_logger,
    plot_learning_curve,
    progress,
    resume_checkpoint,
    save_checkpoint,
    set_fields,
    ship_policy,
)
from learners.sets import (
    INPUTS,
    DataConfig,
    EvalSet,
    TrackerSpec,
    evaluate_policy,
    load_eval_sets,
    save_policy_file,
    track_policy,
)
from learners.supervised_nll import detection_pool, freeze_velocity, nll_epoch
from trackenv.config_io import load_config, to_dict
from trackenv.envs import functional as core
from trackenv.metrics import evaluate
from trackenv.policy.covariance_network import (
    CovarianceNet,
    CovarianceNetConfig,
    load_policy,
    stored_action_scale,
)

__all__ = [
    "SupervisedConfig",
    "load_data",
    "segments",
    "epoch_episodes",
    "packed_policy",
    "train_epoch",
    "train",
    "report",
    "main",
]

# Validation metric that picks the epoch: AMOTA, or the recall of all output boxes (AMOTA is a
# sum over the recall levels 1/40, 2/40, ... that the tracks reach, so the highest reachable
# level, set by this recall, dominates it), ties broken by AMOTA.
SELECT = ("amota", "recall")
# "tracking": the env's reward through the filter; "nll": per-detection Gaussian negative
# log-likelihood of the detection's error against its ground-truth box (and of the zero initial
# velocity against the true one), which makes d the expected squared error given the features.
LOSSES = ("tracking", "nll")


@dataclass(frozen=True)
class SupervisedConfig:
    """Everything of one supervised run (``configs/supervised_*.yaml`` field for field).

    ``tracker``: the tracker trained and evaluated behind (a run config's ``preset``,
    ``overrides``, ``existence``). ``window``: frames per truncated-BPTT window;
    ``segment_frames``: episode length (sequences are cut into segments at a random offset each
    epoch, each segment a fresh tracker); ``batch_segments``: environments stepped together (one
    optimiser step per window). ``gate``: the reward's BEV matching distance (m).
    ``blank_inputs``: observation entries replaced by zeros (ablation: ``score``, ``cav``).
    ``select``: the validation metric that picks the epoch. ``loss``: :data:`LOSSES`;
    ``nll_batch``: detections per CAV per NLL step. ``learn_velocity``: False keeps the
    velocity part of ``P0`` at the default (:func:`learners.supervised_nll.freeze_velocity`).
    ``logger``: the TorchRL logger of the curve (:func:`learners.common.make_logger`: ``csv``
    or ``tensorboard``, into ``out_dir/metrics``).
    """

    data: DataConfig = field(default_factory=DataConfig)
    net: CovarianceNetConfig = field(default_factory=CovarianceNetConfig)
    tracker: TrackerSpec = field(default_factory=TrackerSpec)
    action_scale: float = 1.0
    window: int = 10
    segment_frames: int = 100
    batch_segments: int = 8
    epochs: int = 20
    lr: float = 1e-3
    weight_decay: float = 1e-5
    grad_clip: float = 1.0
    gate: float = 2.0
    seed: int = 0
    blank_inputs: tuple[str, ...] = ()
    select: str = "recall"
    loss: str = "tracking"
    learn_velocity: bool = True
    nll_batch: int = 4096
    protocol: str = "reference"
    out_dir: str = "runs/supervised"
    checkpoint: str = ""
    threads: int = 1
    progress: bool = True
    logger: str = "csv"

    def __post_init__(self):
        check_logger(self.logger, "logger")
        check_numbers(self)
        if self.window < 1 or self.segment_frames < self.window or self.batch_segments < 1:
            raise ValueError(f"need window >= 1, segment_frames >= window, batch_segments >= 1 "
                             f"({self.window}, {self.segment_frames}, {self.batch_segments})")
        if self.epochs < 0 or not self.lr > 0 or self.weight_decay < 0 or not self.grad_clip > 0:
            raise ValueError(f"bad optimiser settings: epochs={self.epochs}, lr={self.lr}, "
                             f"weight_decay={self.weight_decay}, grad_clip={self.grad_clip}")
        if not self.gate > 0 or not self.action_scale > 0:
            raise ValueError(f"gate and action_scale must be > 0 ({self.gate}, "
                             f"{self.action_scale})")
        bad = sorted(set(self.blank_inputs) - set(INPUTS))
        if bad:
            raise ValueError(f"blank_inputs may name {INPUTS}, got {bad[0]!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.nll_batch < 1:
            raise ValueError(f"nll_batch must be >= 1, got {self.nll_batch}")
        if self.select not in SELECT:
            raise ValueError(f"select must be one of {SELECT}, got {self.select!r}")
        core.EnvConfig(window=self.window, gate=self.gate, action_scale=self.action_scale)

    def env_config(self, action_scale: float | None = None) -> core.EnvConfig:
        """The env this run trains and evaluates in (its tracker, gate, action scale; BEV maps
        in the observation when the network reads them)."""
        return core.EnvConfig(tracker=self.tracker.tracker_config(), window=self.window,
                              gate=self.gate, use_bev=self.net.use_bev,
                              action_scale=self.action_scale if action_scale is None
                              else action_scale)


def load_data(config: SupervisedConfig, *, test: bool = False
              ) -> tuple[EvalSet, EvalSet | None, EvalSet | None]:
    """``(train, val, test)`` (:func:`learners.sets.load_eval_sets`); ``test`` (the reported
    split: synthetic test seeds, or V2V4Real ``test_split``) only when asked for."""
    return load_eval_sets(config.data, test=test)


# ----------------------------------------------------------------------------------- episodes


def segments(lengths, length: int, rng: np.random.Generator) -> list[tuple[int, int, int]]:
    """Every sequence ``i`` (``lengths[i]`` frames) cut into pieces ``(i, start, frames)`` of
    ``length`` frames from a random offset (a shorter first piece), shuffled."""
    pieces = []
    for i, n in enumerate(int(v) for v in lengths):
        offset = int(rng.integers(0, length))
        starts = [0] + list(range(offset, n, length))[int(offset == 0):]
        ends = starts[1:] + [n]
        pieces += [(i, a, b - a) for a, b in zip(starts, ends, strict=True) if b - a > 0]
    return [pieces[i] for i in rng.permutation(len(pieces))]


def epoch_episodes(data: core.TrackData, config: SupervisedConfig, *, epoch: int
                   ) -> list[TensorDict]:
    """The episode batches of one epoch (``seq``, ``start``, ``length`` ``(B,)`` int64, ``B <=
    batch_segments``), deterministic given ``(config.seed, epoch)``."""
    rng = np.random.default_rng([config.seed, epoch])
    pieces = segments(data.length.tolist(), config.segment_frames, rng)
    out = []
    for i in range(0, len(pieces), config.batch_segments):
        seq, start, length = (torch.tensor(v, dtype=torch.int64)
                              for v in zip(*pieces[i:i + config.batch_segments], strict=True))
        out.append(TensorDict(seq=seq, start=start, length=length, batch_size=[len(seq)]))
    return out


# ----------------------------------------------------------------------------------- training


def _zero_action(obs: TensorDict) -> TensorDict:
    """The constant covariance (the policy of no network)."""
    return TensorDict(action=obs["boxes"].new_zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,)),
                      batch_size=obs.batch_size)


def packed_policy(net: CovarianceNet, blank=()):
    """The deterministic policy ``action = tanh(net(obs))`` of
    :func:`trackenv.policy.covariance_network.covariance_module` (0 at padded detections), with the
    network run on the valid detections only: per CAV ``c`` its ``N_c`` valid entries of all
    environments are packed into row ``c`` of a ``(1, C, max N_c)`` observation and the output is
    scattered back (padding is most of a ``(B, C, D)`` observation). Entries named in ``blank`` are
    zeroed."""

    def policy(obs: TensorDict) -> TensorDict:
        mask = obs["det_mask"]
        b, c, d = mask.shape
        flat = mask.transpose(0, 1).reshape(c, b * d)  # (C, B D)
        cav, col = torch.nonzero(flat, as_tuple=True)
        rank = (torch.cumsum(flat, 1) - 1)[cav, col]
        width = max(int(flat.sum(1).max()), 1)
        packed = {"det_mask": torch.zeros((1, c, width), dtype=torch.bool).index_put(
            (cav * 0, cav, rank), torch.tensor(True))}
        for key in net.config.in_keys:
            if key == "det_mask":
                continue
            v = torch.zeros_like(obs[key]) if key in blank else obs[key]
            v = v.transpose(0, 1).reshape((c, b * d) + v.shape[3:])
            packed[key] = v.new_zeros((1, c, width) + v.shape[2:]).index_put(
                (cav * 0, cav, rank), v[cav, col])
        z = net(*(packed[k] for k in net.config.in_keys))[0, cav, rank]  # (N, 10)
        out = z.new_zeros((c, b * d, core.ACTION_DIM)).index_put((cav, col), torch.tanh(z))
        action = out.reshape(c, b, d, core.ACTION_DIM).transpose(0, 1)
        return TensorDict(action=action, batch_size=obs.batch_size)

    return policy


def _descend(loss: torch.Tensor, net: CovarianceNet, optimizer: torch.optim.Optimizer,
             grad_clip: float) -> None:
    """One optimiser step on ``loss``: gradients clipped to norm ``grad_clip``."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), grad_clip)
    optimizer.step()


def _windows(policy, data: core.TrackData, episodes: TensorDict, env: core.EnvConfig,
             window: int):
    """Yield ``(loss, steps, paired)`` per window of one episode batch: the window's loss
    ``-sum r / N`` (a graph to the actions when they need gradients), its ``N`` env steps and
    whether any reward came from a pair. The state is detached after each yield."""
    state, obs = core.reset(data, episodes, config=env)
    for _ in range(math.ceil(int(episodes["length"].max()) / window)):
        total, steps, paired = None, 0, False
        for _ in range(window):
            active = state["t"] < state["length"]
            if not bool(active.any()):
                break
            state, obs, reward, _ = core.step(data, state, policy(obs)["action"], config=env)
            total = reward.sum() if total is None else total + reward.sum()
            steps += int(active.sum())
            paired = paired or bool((reward != 0).any())
        yield -total / steps, steps, paired
        state, obs = state.detach(), obs.detach()


def train_epoch(net: CovarianceNet | None, optimizer: torch.optim.Optimizer | None,
                data: core.TrackData, config: SupervisedConfig, *, epoch: int,
                env: core.EnvConfig | None = None) -> dict:
    """One pass over the training sequences ``data`` (in the env's dtype); returns
    ``{"train_loss", "updates", "env_steps", "seconds"}``: the window losses averaged over the
    windows with a pair, their number (optimiser steps when training), and their env steps.
    Deterministic given ``(config.seed, epoch)``. Without ``optimizer`` nothing is updated
    (the loss of ``net``, or of the constant covariance when ``net`` is None, same windows)."""
    env = config.env_config() if env is None else env
    batches = epoch_episodes(data, config, epoch=epoch)
    n_windows = sum(math.ceil(int(b["length"].max()) / config.window) for b in batches)
    bar = progress(range(n_windows), desc=f"epoch {epoch}", enabled=config.progress)
    it = iter(bar)
    losses, n_steps, start = [], 0, time.perf_counter()
    if net is not None:
        net.train(optimizer is not None)
    policy = _zero_action if net is None else packed_policy(net, config.blank_inputs)
    with torch.set_grad_enabled(optimizer is not None):
        for episodes in batches:
            for loss, steps, paired in _windows(policy, data, episodes, env, config.window):
                if paired:
                    if optimizer is not None and loss.requires_grad:  # else no action acted
                        _descend(loss, net, optimizer, config.grad_clip)
                    losses.append(float(loss.detach()))
                    n_steps += steps
                next(it, None)
    if hasattr(bar, "close"):
        bar.close()
    return {"train_loss": float(np.mean(losses)) if losses else float("nan"),
            "updates": len(losses), "env_steps": n_steps, "seconds": time.perf_counter() - start}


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


# ----------------------------------------------------------------------------------- report


REPORT_KEYS = ("AMOTA", "AMOTP", "sAMOTA", "MOTA", "MOTP", "MT", "ML", "IDS", "FRAG", "FP", "FN",
               "Recall", "num_recall_points")


def report(config: SupervisedConfig, policy_path=None, *, data: EvalSet | None = None) -> dict:
    """Metrics on the reported split (V2V4Real ``test_split`` / synthetic test seeds) under
    ``reference`` and ``strict``: ``{"constant": ..., "learned": ..., "oracle": ...}``
    (``learned`` when ``policy_path`` is given, ``oracle`` when the data carries the true
    noise). Reads the test split: log each read (docs/notes)."""
    test = data if data is not None else load_data(config, test=True)[2]
    runs = {"constant": (None, config.action_scale, (), False)}
    if test.oracle is not None:
        runs["oracle"] = (None, config.action_scale, (), True)
    if policy_path is not None:
        payload = torch.load(Path(policy_path), map_location="cpu", weights_only=True)
        runs["learned"] = (load_policy(policy_path).eval(), stored_action_scale(policy_path),
                           tuple(payload.get("blank_inputs", ())), False)
    rows: dict[str, dict] = {}
    for name, (net, scale, blank, oracle) in runs.items():
        tables = track_policy(test, net, config=config.env_config(scale), oracle=oracle,
                              blank=blank)
        rows[name] = {p: {**{k: m[k] for k in REPORT_KEYS}, "warnings": m["warnings"]} for p, m in (
            (p, evaluate(tables, test.labels, list(test.seqmap), protocol=p))
            for p in ("reference", "strict"))}
    return rows


def _override(config: SupervisedConfig, args) -> SupervisedConfig:
    changes = learner_overrides(args)
    return dataclasses.replace(config, **changes) if changes else config


def _print_report(rows: dict) -> None:
    for name, row in rows.items():
        print(f"{name:9s} " + "  ".join(
            f"{proto} AMOTA {m['AMOTA']:.4f} MOTA {m['MOTA']:.4f} recall {m['Recall']:.4f}"
            for proto, m in row.items()))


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
            _print_report(rows)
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
