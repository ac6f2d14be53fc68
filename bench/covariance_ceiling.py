"""How far can a covariance alone move the multi-sensor KF on V2V4Real? Oracle ceilings.

Not a learner and not for choosing anything: the oracles read the labels of the split they
track. With the ``dmstrack`` preset fixed (life cycle, association, output rule), only the
per-detection residuals change; this prints ``reference`` and ``strict`` AMOTA, recall and the
number of recall levels for

- ``constant``: zero residuals (the published constant-covariance row);
- ``per-sequence oracle``: each CAV's RMS error per box dimension over the sequence (matched to
  labels within 2 m), rescaled to mean variance 1 per dimension (relative trust only);
- ``per-detection oracle``: every detection's own absolute error as its standard deviation
  (floor ``--floor``); detections with no label within 2 m get ``--fp-std``;
- with ``--variants``: the per-sequence oracle scaled by 0.5 and 0.7 and the per-detection
  oracle with floors 0.3 and 0.5 m.

Under ``reference`` the AMOTA of ``n`` recall levels is about ``sum_{k<n} k / 1600 + MOTA / 40``
(false positives barely count) plus a few tenths from matches won or lost at the intermediate
thresholds: 37 levels give ~43.85, a 38th level needs recall >= 37/40 = 0.925.

::

    .venv/bin/python -m bench.covariance_ceiling [--data ../shared/data/v2v4real] [--split test]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from trackenv import geometry
from trackenv.data.v2v4real import load_detection_folders, load_label_folder, read_seqmap
from trackenv.envs.rollout import run_batch
from trackenv.envs.track_data import pad_detections
from trackenv.metrics import evaluate
from trackenv.tracker import TrackerConfig

REPO = Path(__file__).resolve().parents[1]
MATCH_M = 2.0  # ground-plane distance for a detection to count as a label's detection


def detection_errors(batch, labels, seqmap):
    """``err (T, B, C, D, 7)`` absolute internal-order errors and ``matched (T, B, C, D)``."""
    mask, boxes = batch.det_mask.transpose(0, 1), batch.boxes.transpose(0, 1)  # (T, B, ...)
    err = np.zeros(tuple(mask.shape) + (7,))
    matched = np.zeros(tuple(mask.shape), dtype=bool)
    for b, entry in enumerate(seqmap):
        gt_all = labels[entry.name]
        for t in range(entry.num_frames):
            gt = geometry.file_to_internal(gt_all.box3d[gt_all.frame == entry.first + t])
            for c in range(batch.num_cavs):
                idx = np.flatnonzero(mask[t, b, c].numpy())
                if not len(idx) or not len(gt):
                    continue
                det = boxes[t, b, c, idx].numpy()
                dist = np.linalg.norm(det[:, None, [0, 2]] - gt[None, :, [0, 2]], axis=-1)
                r, k = linear_sum_assignment(dist)
                ok = dist[r, k] < MATCH_M
                e = np.abs(det[r[ok]] - gt[k[ok]])
                e[:, 3] = np.abs((e[:, 3] + np.pi / 2) % np.pi - np.pi / 2)  # yaw mod pi
                err[t, b, c, idx[r[ok]]] = e
                matched[t, b, c, idx[r[ok]]] = True
    return err, matched


def per_sequence_std(err, matched):
    """``(B, C, 7)`` RMS error per sequence and CAV, rescaled to mean variance 1 per dim."""
    rms = np.ones(err.shape[1:3] + (7,))
    for b in range(err.shape[1]):
        for c in range(err.shape[2]):
            m = matched[:, b, c]
            if m.any():
                rms[b, c] = np.sqrt((err[:, b, c][m] ** 2).mean(0))
    return rms / np.sqrt((rms ** 2).mean(1, keepdims=True))


def _per_detection(err, matched, floor: float, fp_std: float):
    """Each detection's own absolute error as its standard deviation (``>= floor``);
    ``fp_std`` where no label is within reach."""
    return np.where(matched[..., None], np.maximum(err, floor), fp_std)


def _residual_fn(std):
    """Replays ``std (T, B, C, D, 7)`` frame by frame as residuals ``s = std - 1``."""
    res = torch.zeros(std.shape[:-1] + (10,), dtype=torch.float64)
    res[..., :7] = torch.as_tensor(std) - 1.0
    frames = iter(res)
    return lambda frame: next(frames)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "v2v4real")
    parser.add_argument("--split", default="test")
    parser.add_argument("--floor", type=float, default=0.1)
    parser.add_argument("--fp-std", type=float, default=1.0)
    parser.add_argument("--variants", action="store_true")
    args = parser.parse_args(argv)
    seqmap = read_seqmap(args.data / "labels" / args.split / "seqmap.txt")
    folders = [args.data / "detections" / "pointpillars" / args.split / c for c in ("ego", "1")]
    loaded = load_detection_folders(folders, seqmap)
    batch = pad_detections([(e, loaded[e.name]) for e in seqmap])
    labels = load_label_folder(args.data / "labels" / args.split, seqmap)
    err, matched = detection_errors(batch, labels, seqmap)
    seq_std = np.broadcast_to(per_sequence_std(err, matched)[None, :, :, None],
                              err.shape).copy()
    runs = [("constant", None), ("per-sequence oracle", seq_std),
            ("per-detection oracle", _per_detection(err, matched, args.floor, args.fp_std))]
    if args.variants:
        runs += [(f"per-sequence x{k}", seq_std * k) for k in (0.5, 0.7)]
        runs += [(f"per-detection, floor {f}", _per_detection(err, matched, f, args.fp_std))
                 for f in (0.3, 0.5)]
    config = TrackerConfig.preset("dmstrack")
    print(f"{args.split}: dmstrack preset, {sum(e.num_frames for e in seqmap)} frames")
    for name, std in runs:
        fn = None if std is None else _residual_fn(std)
        tables, _ = run_batch(batch, config, residual_fn=fn)
        tracks = {e.name: t for e, t in zip(seqmap, tables, strict=True)}
        cells = []
        for protocol in ("reference", "strict"):
            r = evaluate(tracks, labels, seqmap, protocol=protocol)
            cells.append(f"{protocol} AMOTA {100 * r['AMOTA']:6.2f} recall {r['Recall']:.4f}"
                         f" levels {r['num_recall_points']}")
        print(f"  {name:<22} " + " | ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
