"""Does a covariance chosen on the V2V4Real train split transfer to test? Two diagnostics.

Not a learner and not for choosing anything that ships.

- ``--residuals SPEC [SPEC ...]``: the ``dmstrack`` preset with constant residuals, one run per
  spec, on ``--split``; prints reference AMOTA, MOTA, recall and recall levels. A spec is
  ``CAVS:DIMS=VALUE`` joined by ``;``, ``CAVS`` and ``DIMS`` comma lists or ``*``; e.g.
  ``"*:0,1,2,3,4,5,6=-0.5"`` sets every CAV's first seven standard deviations to 0.5 (residual
  -0.5 on the preset's 1), ``"1:1=0.5"`` CAV 1's vertical one to 1.5, ``"*:*=0"`` is constant.
- ``--offsets``: per sequence and CAV, the vertical (file ``y``) RMS error against the labels
  (nearest label within 2 m) beside the frame-to-frame jitter of the CAV's own boxes (nearest box
  of the previous frame within 1.5 m, RMS difference / sqrt 2): when errors are much larger than
  the jitter they are persistent offsets, which the detections alone do not reveal.

::

    .venv/bin/python -m bench.covariance_transfer --split train --residuals "*:*=0" \\
        "*:0,1,2,3,4,5,6=-0.5"
    .venv/bin/python -m bench.covariance_transfer --split test --offsets
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from trackenv.data.v2v4real import load_detection_folders, load_label_folder, read_seqmap
from trackenv.envs.rollout import run_batch
from trackenv.envs.track_data import pad_detections
from trackenv.metrics import evaluate
from trackenv.tracker import TrackerConfig

REPO = Path(__file__).resolve().parents[1]
CAVS = ("ego", "1")
LABEL_GATE_M = 2.0
JITTER_GATE_M = 1.5
FILE_Y = 4  # file order (h, w, l, x, y, z, ry): y is vertical; x, z the ground plane


def parse_spec(spec: str, num_cavs: int) -> torch.Tensor:
    """``(C, 10)`` constant residuals from ``CAVS:DIMS=VALUE[;...]``."""
    res = torch.zeros((num_cavs, 10), dtype=torch.float64)
    for part in spec.split(";"):
        try:
            cavs, rest = part.split(":")
            dims, value = rest.split("=")
            cav_ids = range(num_cavs) if cavs == "*" else [int(c) for c in cavs.split(",")]
            dim_ids = range(10) if dims == "*" else [int(d) for d in dims.split(",")]
            for c in cav_ids:
                res[c, list(dim_ids)] = float(value)
        except (ValueError, IndexError) as err:
            raise ValueError(f"bad residual spec {part!r} ({err})") from err
    return res


def _nearest(a, b, gate):
    """Rows ``i`` of ``a`` and ``j`` of ``b`` whose ground-plane centres are nearest, < gate."""
    if not len(a) or not len(b):
        return np.zeros(0, int), np.zeros(0, int)
    dist, j = cKDTree(b[:, [3, 5]]).query(a[:, [3, 5]])
    ok = dist < gate
    return np.flatnonzero(ok), j[ok]


def offsets(seqmap, loaded, labels) -> None:
    print("| sequence | CAV | boxes | vertical error RMS (m) | frame-to-frame jitter (m) |")
    print("|---|---|---|---|---|")
    for entry in seqmap:
        gt_all = labels[entry.name]
        for cav, table in zip(CAVS, loaded[entry.name], strict=True):
            err, jitter, prev = [], [], None
            for f in range(entry.first, entry.last + 1):
                cur = table.box3d[table.frame == f]
                i, j = _nearest(cur, gt_all.box3d[gt_all.frame == f], LABEL_GATE_M)
                err.append(cur[i, FILE_Y] - gt_all.box3d[gt_all.frame == f][j, FILE_Y])
                if prev is not None:
                    i, j = _nearest(cur, prev, JITTER_GATE_M)
                    jitter.append(cur[i, FILE_Y] - prev[j, FILE_Y])
                prev = cur
            err, jitter = np.concatenate(err), np.concatenate(jitter or [np.zeros(0)])
            if len(err) and len(jitter):
                print(f"| {entry.name} | {cav} | {len(err)} | {np.sqrt(np.mean(err ** 2)):.2f} |"
                      f" {np.sqrt(np.mean(jitter ** 2) / 2):.2f} |")


def residual_runs(seqmap, loaded, labels, specs) -> None:
    batch = pad_detections([(e, loaded[e.name]) for e in seqmap])
    config = TrackerConfig.preset("dmstrack")
    for spec in specs:
        res = parse_spec(spec, batch.num_cavs)
        tables, _ = run_batch(batch, config, residual_fn=lambda frame, res=res: res[
            None, :, None, :].expand(tuple(frame["score"].shape) + (10,)))
        tracks = {e.name: t for e, t in zip(seqmap, tables, strict=True)}
        r = evaluate(tracks, labels, seqmap, protocol="reference")
        print(f"  {spec:<36} AMOTA {100 * r['AMOTA']:6.2f}  MOTA {100 * r['MOTA']:6.2f}"
              f"  recall {r['Recall']:.4f}  levels {r['num_recall_points']}", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "v2v4real")
    parser.add_argument("--split", default="train")
    parser.add_argument("--residuals", nargs="*", default=[])
    parser.add_argument("--offsets", action="store_true")
    args = parser.parse_args(argv)
    seqmap = read_seqmap(args.data / "labels" / args.split / "seqmap.txt")
    folders = [args.data / "detections" / "pointpillars" / args.split / c for c in CAVS]
    loaded = load_detection_folders(folders, seqmap)
    labels = load_label_folder(args.data / "labels" / args.split, seqmap)
    print(f"{args.split}: {len(seqmap)} sequences, {sum(e.num_frames for e in seqmap)} frames")
    if args.offsets:
        offsets(seqmap, loaded, labels)
    if args.residuals:
        residual_runs(seqmap, loaded, labels, args.residuals)
    return 0


if __name__ == "__main__":
    sys.exit(main())
