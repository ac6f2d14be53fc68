"""Tracking over an imperfect V2V link: AMOTA for latency x packet loss (not a test).

    .venv/bin/python -m bench.link_robustness --data ../shared/data/v2v4real --split train
    .venv/bin/python -m bench.link_robustness --synthetic [--synth-seed 1000 --sequences 4]

For every latency in ``--latency-ms`` (default 0 100 200 300) and loss in ``--loss`` (default
0 0.1 0.3 0.5) on CAV 1's link (Bernoulli, ``--seed``), the multi-sensor KF (``dmstrack``,
constant covariance) tracks the split and is evaluated under both protocols. Two fusions of the
delayed boxes: ``age-aware`` (the tracker's: associated at their capture time, predicted to the
current frame, noise inflated; :func:`trackenv.tracker.step`) and ``as fresh`` (the same
delivered boxes with their age dropped: what a tracker unaware of the link does). The receiver
alone (every message lost) is the floor. On synthetic data the tracker compensates the
receiver's motion with its true poses (``--poses``) and the delayed boxes are moved into the
receiver's frame at their arrival; V2V4Real has no poses.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from trackenv.data import v2v_link as link
from trackenv.data.v2v4real import load_detection_folders, load_label_folder, read_seqmap
from trackenv.envs import rollout as sequence
from trackenv.envs import track_data as padded
from trackenv.geometry.ego_motion import relative_motion
from trackenv.metrics import evaluate
from trackenv.tracker import TrackerConfig

REPO = Path(__file__).resolve().parents[1]


def v2v4real(root: Path, split: str):
    seqmap = read_seqmap(root / "labels" / split / "seqmap.txt")
    folders = [root / "detections" / "pointpillars" / split / c for c in ("ego", "1")]
    loaded = load_detection_folders(folders, seqmap)
    return seqmap, [(e, loaded[e.name]) for e in seqmap], load_label_folder(
        root / "labels" / split, seqmap)


def synthetic(seed: int, sequences: int):
    """The synthetic test split and the receiver's true world poses (delayed boxes are moved
    into the receiver's frame at their arrival)."""
    from trackenv.data import synthetic as syn

    scen = syn.generate(syn.SynthConfig.default(sequences=sequences), seed=seed, split="test")
    seqs = [(e, list(s.detections)) for e, s in zip(scen.seqmap, scen.sequences, strict=True)]
    t_max = max(e.num_frames for e in scen.seqmap)
    motions = [relative_motion(s.receiver_pose, "v2v4real") for s in scen.sequences]
    padded = np.stack([np.pad(m, ((0, t_max - len(m)), (0, 0))) for m in motions])
    return list(scen.seqmap), seqs, dict(scen.labels), motions, padded


def amota(seqmap, labels, sequences, ages, config, ego=None) -> tuple[float, float]:
    data = padded.pad_detections(sequences, ages=ages)
    tables, _ = sequence.run_batch(data, config, ego=ego)
    tracks = {e.name: t for e, t in zip(seqmap, tables, strict=True)}
    return tuple(100 * evaluate(tracks, labels, seqmap, protocol=p)["AMOTA"]
                 for p in ("reference", "strict"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "v2v4real")
    parser.add_argument("--split", default="train")
    parser.add_argument("--synthetic", action="store_true")
    parser.add_argument("--synth-seed", type=int, default=1000)
    parser.add_argument("--sequences", type=int, default=4)
    parser.add_argument("--latency-ms", type=float, nargs="+", default=[0, 100, 200, 300])
    parser.add_argument("--loss", type=float, nargs="+", default=[0, 0.1, 0.3, 0.5])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.synthetic:
        seqmap, seqs, labels, motions, ego = synthetic(args.synth_seed, args.sequences)
        print(f"synthetic test seed {args.synth_seed}, {len(seqs)} sequences")
    else:
        seqmap, seqs, labels = v2v4real(args.data, args.split)
        motions = ego = None
        print(f"V2V4Real {args.split}, {len(seqs)} sequences")
    config = TrackerConfig.preset("dmstrack")
    alone = amota(seqmap, labels, link.deliver_sequences(
        seqs, (link.LinkConfig(packet_loss=1.0),), args.seed)[0], None, config, ego)
    print(f"receiver alone: reference {alone[0]:.2f}, strict {alone[1]:.2f}")
    print("| latency ms | loss | age-aware ref | strict | as fresh ref | strict |")
    print("|---|---|---|---|---|---|")
    for latency in args.latency_ms:
        for loss in args.loss:
            cfg = link.LinkConfig(latency_ms=latency, packet_loss=loss)
            got, ages = link.deliver_sequences(seqs, (cfg,), args.seed, motions=motions)
            aware = amota(seqmap, labels, got, ages, config, ego)
            fresh = amota(seqmap, labels, got, None, config, ego) if latency else aware
            print(f"| {latency:g} | {100 * loss:g}% | {aware[0]:.2f} | {aware[1]:.2f} |"
                  f" {fresh[0]:.2f} | {fresh[1]:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
