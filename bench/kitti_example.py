"""A generated KITTI-format data set (no KITTI data ships with trackenv) and the AB3DMOT-style run
on it end to end: per-class detection folders, KITTI's frame-count sequence map, oxts poses,
camera-axis boxes.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.kitti_example --out /tmp/kitti-example

Written under ``--out`` (AB3DMOT's / KITTI's layout):

    KITTI/tracking/training/label_02/NNNN.txt     labels (17 fields, type Car)
    KITTI/tracking/training/oxts/NNNN.txt         receiver GPS/IMU, one line per frame
    KITTI/evaluate_tracking.seqmap.val            ``NNNN empty 000000 COUNT`` (frame counts)
    detection/pointrcnn_Car_val/NNNN.txt          AB3DMOT detection files of class Car

The scenes are ``trackenv synth``'s (curves and intersections, the receiver turning), the boxes
converted from its LiDAR-like axes (x forward, y up at the box centre, z left, heading
``(cos a, sin a)``) to KITTI camera axes (x right, y down at the box bottom, z forward):
``(x, y, z) = (-z_f, h/2 - y_f, x_f)``, ``ry = wrap(-a - pi/2)``. Then the script runs
``trackenv track --category car`` (ids continuing as AB3DMOT's) with and without ``--poses
... --axes kitti`` and ``trackenv eval`` on both, and prints the two tables.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from bench.ego_motion import turning_config
from trackenv import cli
from trackenv.data.poses import write_oxts
from trackenv.data.synthetic import generate
from trackenv.data.v2v4real import DetectionTable, write_detections, write_tracking


def _to_camera(box3d: np.ndarray) -> np.ndarray:
    """File-order boxes ``(h, w, l, x, y, z, ry)`` from synth's axes to KITTI camera axes."""
    out = box3d.copy()
    h, xf, yf, zf, a = box3d[:, 0], box3d[:, 3], box3d[:, 4], box3d[:, 5], box3d[:, 6]
    out[:, 3], out[:, 4], out[:, 5] = -zf, h / 2 - yf, xf
    ry = -a - np.pi / 2
    out[:, 6] = np.where(ry < -np.pi, ry + 2 * np.pi, np.where(ry >= np.pi, ry - 2 * np.pi, ry))
    return out


def write_kitti(out: Path, *, sequences: int, seed: int) -> dict[str, Path]:
    """Write the layout above; returns its paths."""
    scenario = generate(turning_config(sequences), seed=seed, split="test")
    root = out / "KITTI" / "tracking" / "training"
    paths = {"labels": root / "label_02", "oxts": root / "oxts",
             "seqmap": out / "KITTI" / "evaluate_tracking.seqmap.val",
             "detections": out / "detection" / "pointrcnn_{category}_val"}
    det_dir = Path(str(paths["detections"]).replace("{category}", "Car"))
    lines = []
    for seq in scenario.sequences:
        lab = seq.labels
        write_tracking(paths["labels"] / f"{seq.name}.txt",
                       dataclasses.replace(lab, box3d=_to_camera(lab.box3d)), with_score=False)
        det: DetectionTable = seq.detections[0]
        write_detections(det_dir / f"{seq.name}.txt",
                         dataclasses.replace(det, box3d=_to_camera(det.box3d)))
        write_oxts(paths["oxts"] / f"{seq.name}.txt", seq.receiver_pose, "v2v4real")
        lines.append(f"{seq.name} empty 000000 {seq.num_frames:06d}\n")
    paths["seqmap"].write_text("".join(lines), encoding="utf-8")
    return paths


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--sequences", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    p = write_kitti(args.out, sequences=args.sequences, seed=args.seed)
    for name, extra in (("plain", []), ("ego", ["--poses", str(p["oxts"]), "--axes", "kitti"])):
        results = args.out / "results" / f"pointrcnn_val_{name}"
        argv_track = ["track", "--detections", str(p["detections"]), "--seqmap", str(p["seqmap"]),
                      "--category", "car", "--out", str(results), *extra]
        print("$ trackenv " + " ".join(argv_track))
        if cli.main(argv_track) != 0:
            return 1
        for protocol in ("reference", "strict"):
            argv_eval = ["eval", "--tracks", str(results), "--labels", str(p["labels"]),
                         "--seqmap", str(p["seqmap"]), "--category", "car",
                         "--protocol", protocol]
            print("$ trackenv " + " ".join(argv_eval))
            if cli.main(argv_eval) != 0:
                return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
