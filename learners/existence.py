"""Learned track existence score: fit ``P(box is a true positive | track features)``.

The tracker (a ``preset`` plus ``overrides``) runs over the training split; every output box is
labelled a true positive when the per-frame Hungarian matching of output boxes to ground truth
(3D IoU, every label counted, as the ``strict`` protocol counts them) gives it a label with
IoU >= ``iou_threshold``. A small tanh MLP (``hidden`` widths; none: logistic regression) is
fitted on the :func:`trackenv.tracker.existence_features` of the boxes by Adam on the binary
cross-entropy. With ``folds`` > 1 it first reports the ``strict`` / ``reference`` AMOTA of
sequence-wise held-out folds (sequence ``i`` in fold ``i % folds``), then fits on every sequence
and writes the JSON checkpoint that ``trackenv track --config`` loads (``existence:`` key)::

    python -m learners.existence --config configs/existence_v2v4real.yaml

On screen: a progress bar per fit (steps, loss) and each fold's held-out AMOTA (%) as it comes.
Into ``out_dir``: ``log.json`` / ``log.csv`` (one record per ``log_every`` steps of each fit,
``fit`` = ``fold0``, ..., ``all``, with the loss, and one per fit with its AMOTA, fractions) and
the same scalars through the TorchRL logger (``logger``, :func:`learners.common.make_logger`)
in ``out_dir/metrics/`` (e.g. ``scalars/fold0/loss.csv``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from learners.checks import check_numbers
from learners.common import (
    RunLog,
    atomic_write_text,
    check_logger,
    is_shipped,
    log_warnings,
    make_logger,
    seed_everything,
    set_fields,
)
from trackenv.config_io import load_config
from trackenv.data.v2v4real import load_detection_folders, load_label_folder, read_seqmap
from trackenv.envs.rollout import existence_rows, run_batch
from trackenv.envs.track_data import pad_detections
from trackenv.metrics import evaluate
from trackenv.metrics.iou import iou_3d_matrix
from trackenv.tracker import EXISTENCE_FEATURES, TrackerConfig, existence_probability
from trackenv.tracker.existence_model import FORMAT

__all__ = ["ExistenceConfig", "tp_labels", "existence_mlp", "flat_params", "fit_existence", "main"]

@dataclass(frozen=True)
class ExistenceConfig:
    """``detections``: one folder per CAV (receiver first), ``labels``: the label folder (its
    ``seqmap.txt`` lists the sequences); the tracker: ``preset`` and ``overrides``; the model:
    ``hidden`` widths, ``steps`` of Adam (``lr``, ``weight_decay``) on minibatches of
    ``batch_size`` boxes, ``seed``; ``folds`` for the held-out report (1: none); ``out``: the
    checkpoint written. ``out_dir``: the run's log folder (module docstring), ``log_every``
    steps between loss records, ``logger`` (``csv`` or ``tensorboard``), ``progress``: the
    progress bar."""

    detections: tuple[str, ...] = ()
    labels: str = ""
    preset: str = "dmstrack"
    overrides: dict[str, Any] = field(default_factory=dict)
    hidden: tuple[int, ...] = (32, 32)
    steps: int = 400
    batch_size: int = 8192
    lr: float = 1e-2
    weight_decay: float = 1e-5
    seed: int = 0
    folds: int = 2
    iou_threshold: float = 0.25
    out: str = "checkpoints/v2v4real_existence.json"
    out_dir: str = "runs/existence"
    log_every: int = 20
    logger: str = "csv"
    progress: bool = True

    def __post_init__(self):
        check_logger(self.logger, "ExistenceConfig.logger")
        check_numbers(self)
        if not self.detections:
            raise ValueError("ExistenceConfig.detections needs at least one folder")
        for name in ("steps", "batch_size", "folds", "log_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ExistenceConfig.{name} must be an integer >= 1 ({value!r})")
        for name in ("lr", "iou_threshold"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ExistenceConfig.{name} must be finite and > 0 ({value})")
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise ValueError(f"ExistenceConfig.weight_decay must be >= 0 ({self.weight_decay})")
        if any(h < 1 for h in self.hidden):
            raise ValueError(f"ExistenceConfig.hidden widths must be >= 1 ({self.hidden})")
        self.tracker_config()

    def tracker_config(self) -> TrackerConfig:
        return TrackerConfig.preset(self.preset, **self.overrides)


def tp_labels(frame: np.ndarray, box3d: np.ndarray, gt_frame: np.ndarray, gt_box3d: np.ndarray,
              *, iou_threshold: float) -> np.ndarray:
    """``(N,)`` bool: output row ``i`` (``frame (N,)``, file-order ``box3d (N, 7)``) is matched
    to a label of its frame with 3D IoU >= ``iou_threshold`` by the per-frame Hungarian
    assignment that maximises the summed IoU."""
    tp = np.zeros(len(frame), dtype=bool)
    for f in np.unique(frame):
        rows = np.flatnonzero(frame == f)
        gt = gt_box3d[gt_frame == f]
        if not len(gt):
            continue
        iou = iou_3d_matrix(box3d[rows], gt)
        r, k = linear_sum_assignment(-iou)
        tp[rows[r[iou[r, k] >= iou_threshold]]] = True
    return tp


def existence_mlp(phi: np.ndarray, hidden) -> tuple[torch.nn.Sequential, torch.Tensor, np.ndarray,
                                                   np.ndarray]:
    """A fresh existence MLP (tanh hidden layers of widths ``hidden``, one logit) for features
    ``phi (N, F)``, with the standardisation ``u = (phi - mu) / sd`` (``sd = 1`` where a feature
    is constant): returns ``(net, u, mu, sd)``."""
    mu, sd = phi.mean(0), phi.std(0)
    sd = np.where(sd > 0, sd, 1.0)
    u = torch.as_tensor((phi - mu) / sd, dtype=torch.float32)
    widths = (phi.shape[1], *hidden)
    layers: list[torch.nn.Module] = []
    for i, o in zip(widths[:-1], widths[1:], strict=True):
        layers += [torch.nn.Linear(i, o), torch.nn.Tanh()]
    return torch.nn.Sequential(*layers, torch.nn.Linear(widths[-1], 1)), u, mu, sd


def flat_params(net: torch.nn.Sequential, mu: np.ndarray, sd: np.ndarray) -> list[float]:
    """Parameters in :func:`trackenv.tracker.existence_probability`'s layout."""
    parts = [mu, sd]
    for layer in net:
        if isinstance(layer, torch.nn.Linear):
            parts += [layer.weight.detach().double().T.numpy().ravel(),
                      layer.bias.detach().double().numpy()]
    return [float(v) for v in np.concatenate(parts)]


def fit_existence(phi: np.ndarray, label: np.ndarray, config: ExistenceConfig, *,
                  report: Callable[[int, float], None] | None = None) -> list[float]:
    """Fit the MLP on features ``phi (N, F)`` and labels ``(N,)``; returns the flat params.
    ``report(step, loss)`` is called after each Adam step (1 .. ``config.steps``)."""
    seed_everything(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    net, u, mu, sd = existence_mlp(phi, config.hidden)
    y = torch.as_tensor(label, dtype=torch.float32)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    for step in range(1, config.steps + 1):
        idx = torch.randint(0, len(y), (min(config.batch_size, len(y)),), generator=generator)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(net(u[idx])[:, 0], y[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if report is not None:
            report(step, float(loss.detach()))
    return flat_params(net, mu, sd)


@contextlib.contextmanager
def _fit_progress(runlog: RunLog, fit: str, config: ExistenceConfig):
    """A ``report`` for :func:`fit_existence`: a progress bar (steps, loss) when
    ``config.progress``, and a ``runlog`` record every ``log_every`` steps and at the last."""
    from tqdm import tqdm

    bar = tqdm(total=config.steps, desc=f"existence {fit}", disable=not config.progress,
               mininterval=0.5, leave=False, dynamic_ncols=True, file=sys.stderr)

    def report(step: int, loss: float) -> None:
        bar.update(1)
        if step % config.log_every == 0 or step == config.steps:
            bar.set_postfix(loss=f"{loss:.4f}")  # redrawn: the step count and this loss
            runlog.append({"fit": fit, "step": step, "loss": loss})

    try:
        yield report
    finally:
        bar.close()


def _amota(names, tables, labels, seqmap, log, what: str) -> dict[str, float]:
    """AMOTA of ``names`` under both protocols, the results' warnings logged as ``what``."""
    entries = [e for e in seqmap if e.name in names]
    chosen = {n: tables[n] for n in names}
    results = {p: evaluate(chosen, labels, entries, protocol=p) for p in ("strict", "reference")}
    for p, m in results.items():
        log_warnings(m, log, f"{what}, {p}")
    return {p: float(m["AMOTA"]) for p, m in results.items()}


def _rescored(tables, phis, names, params, hidden):
    return {n: dataclasses.replace(tables[n], score=existence_probability(phis[n], params, hidden))
            for n in names}


def run(config: ExistenceConfig, *, log=print) -> dict:
    """Track, label, report held-out folds, fit on everything; returns the checkpoint dict."""
    start = time.perf_counter()
    seqmap = read_seqmap(Path(config.labels) / "seqmap.txt")
    loaded = load_detection_folders([Path(d) for d in config.detections], seqmap)
    labels = load_label_folder(Path(config.labels), seqmap)
    batch = pad_detections([(e, loaded[e.name]) for e in seqmap])
    tracker_config = config.tracker_config()
    results, _, features = run_batch(batch, tracker_config,
                                     collect=functools.partial(existence_rows,
                                                               config=tracker_config))
    names = [e.name for e in seqmap]
    tables, phis = dict(zip(names, results, strict=True)), dict(zip(names, features, strict=True))
    tp = {n: tp_labels(t.frame, t.box3d, labels[n].frame, labels[n].box3d,
                       iou_threshold=config.iou_threshold) for n, t in tables.items()}
    boxes, positives = sum(len(t.frame) for t in tables.values()), sum(v.sum() for v in tp.values())
    log(f"tracked {len(names)} sequences: {boxes} boxes, {positives} true positives"
        f" ({time.perf_counter() - start:.0f} s)")
    out = Path(config.out_dir)
    runlog = RunLog(out / "log", logger=make_logger(config.logger, out), step="step", group="fit")
    folds = []
    for k in range(config.folds if config.folds > 1 else 0):
        held = [n for i, n in enumerate(names) if i % config.folds == k]
        fit_on = [n for n in names if n not in held]
        with _fit_progress(runlog, f"fold{k}", config) as report:
            params = fit_existence(np.concatenate([phis[n] for n in fit_on]),
                                   np.concatenate([tp[n] for n in fit_on]), config,
                                   report=report)
        before = _amota(held, tables, labels, seqmap, log, f"fold {k} before")
        after = _amota(held, _rescored(tables, phis, held, params, config.hidden), labels, seqmap,
                       log, f"fold {k} held-out")
        folds.append({"held_out": held, "before": before, "after": after})
        runlog.append({"fit": f"fold{k}", "step": config.steps,
                       **{f"held_out_{p}_amota_before": v for p, v in before.items()},
                       **{f"held_out_{p}_amota": v for p, v in after.items()}})
        log(f"fold {k}: held-out strict AMOTA {100 * before['strict']:.2f} ->"
            f" {100 * after['strict']:.2f} %, reference {100 * before['reference']:.2f} ->"
            f" {100 * after['reference']:.2f} %")
    with _fit_progress(runlog, "all", config) as report:
        params = fit_existence(np.concatenate([phis[n] for n in names]),
                               np.concatenate([tp[n] for n in names]), config, report=report)
    fitted = _amota(names, _rescored(tables, phis, names, params, config.hidden), labels, seqmap,
                    log, "in-sample")
    runlog.append({"fit": "all", "step": config.steps,
                   **{f"in_sample_{p}_amota": v for p, v in fitted.items()}})
    runlog.close()
    log(f"fitted on all {len(names)} sequences (in-sample): strict AMOTA"
        f" {100 * fitted['strict']:.2f} %, reference {100 * fitted['reference']:.2f} %"
        f" ({time.perf_counter() - start:.0f} s); log in {out}")
    return {
        "format": FORMAT, "features": list(EXISTENCE_FEATURES), "hidden": list(config.hidden),
        "params": params, "tracker": {"preset": config.preset, "overrides": config.overrides},
        "fit": {"sequences": names, "folds": folds, "in_sample": fitted,
                "config": {k: v for k, v in dataclasses.asdict(config).items()
                           if k not in ("overrides",)}},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="YAML file of ExistenceConfig fields")
    parser.add_argument("--set", nargs="*", default=(), metavar="KEY=VALUE",
                        help="override config fields (dotted keys for nested ones)")
    parser.add_argument("--out", default=None, help="checkpoint path (overrides the config)")
    parser.add_argument("--out-dir", default=None, help="log folder (overrides out_dir)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--ship", action="store_true",
                        help="allow writing into the shipped checkpoints/ folder")
    args = parser.parse_args(argv)
    try:
        config = set_fields(load_config(args.config, ExistenceConfig), args.set)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    changes = {"out": args.out, "out_dir": args.out_dir,
               "progress": False if args.no_progress else None}
    config = dataclasses.replace(config, **{k: v for k, v in changes.items() if v is not None})
    if is_shipped(config.out) and not args.ship:
        print(f"error: {config.out} is a shipped checkpoint: pass --ship to replace it, or"
              " --out FILE", file=sys.stderr)
        return 2
    checkpoint = run(config)
    Path(config.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(config.out, json.dumps(checkpoint) + "\n")
    print(f"wrote {config.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
