"""AMOTA with and without ego-motion compensation on synthetic data with a turning, accelerating
receiver.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.ego_motion [--sequences 8] [--seed 0]

The synthetic detections and labels are in the receiver's frame at each frame (as V2V4Real's and
KITTI's): a receiver that turns or changes speed makes every object's ego-frame motion
non-constant, which the constant-velocity filter cannot follow. The scenes here are curves
(radius 40-90 m) and intersections where the receiver always turns and stops / starts at
lights. The same detections are tracked three ways and evaluated against the same labels
(receiver frame): no compensation; compensation with the receiver poses ``trackenv synth``
writes (``poses/``, ``--axes v2v4real``; the ``oxts/`` files give the same motion); and, as a
control, the same poses with the rotation turned the wrong way (``--axes kitti``). Printed:
AMOTA / sAMOTA / MOTA / IDS under both protocols, single-sensor AB3DMOT (receiver's detections,
preset ``ab3dmot``) and the two-CAV multi-sensor KF (preset ``dmstrack``).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import torch

from trackenv.commands.track import ego_motions, track_to_folder
from trackenv.data.synthetic import SynthConfig, generate, write_scenario
from trackenv.data.v2v4real import read_seqmap
from trackenv.metrics import evaluate_folders
from trackenv.tracker import TrackerConfig


def turning_config(sequences: int) -> SynthConfig:
    """Curves and intersections only; the receiver turns at every intersection."""
    base = SynthConfig.default(sequences=sequences)
    road = dataclasses.replace(base.scene.road, layout_weights=(0.0, 0.4, 0.6),
                               curve_radius=(40.0, 90.0), curve_angle_deg=(60.0, 110.0))
    scene = dataclasses.replace(base.scene, road=road, ego_turn_prob=1.0)
    return dataclasses.replace(base, scene=scene)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="ab3dmot-ego-") as tmp:
        root = write_scenario(generate(turning_config(args.sequences), seed=args.seed,
                                       split="test"), Path(tmp) / "data")
        labels = root / "labels" / "test"
        seqmap = read_seqmap(labels / "seqmap.txt")
        runs = {"none": None,
                "poses": ego_motions(root / "poses" / "test", seqmap, "v2v4real"),
                "oxts": ego_motions(root / "oxts" / "test", seqmap, "v2v4real"),
                "wrong sense": ego_motions(root / "poses" / "test", seqmap, "kitti")}
        det = root / "detections" / "test"
        rows = {"ab3dmot (ego only)": ("ab3dmot", [det / "ego"]),
                "dmstrack (2 CAVs)": ("dmstrack", [det / "ego", det / "1"])}
        print(f"{args.sequences} sequences x {seqmap[0].num_frames} frames, seed {args.seed}")
        print(f"{'tracker':20} {'compensation':13} {'protocol':9} {'AMOTA':>7} {'sAMOTA':>7}"
              f" {'MOTA':>7} {'IDS':>5} {'FRAG':>5}")
        for row, (preset, folders) in rows.items():
            for name, ego in runs.items():
                out = Path(tmp) / "tracks" / preset / name.replace(" ", "_")
                track_to_folder(folders, out, TrackerConfig.preset(preset), seqmap, batch=True,
                                ego=ego, progress=False)
                for protocol in ("reference", "strict"):
                    m = evaluate_folders(out, labels, protocol=protocol)
                    print(f"{row:20} {name:13} {protocol:9} {100 * m['AMOTA']:7.2f}"
                          f" {100 * m['sAMOTA']:7.2f} {100 * m['MOTA']:7.2f} {m['IDS']:5d}"
                          f" {m['FRAG']:5d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
