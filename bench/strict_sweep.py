"""Sweep of false-positive controls of the multi-sensor tracker on the V2V4Real TRAIN split.

Prints one row per setting: train ``strict`` AMOTA and train ``reference`` AMOTA. Only the train
split is read (settings are chosen here, never on test)::

    .venv/bin/python -m bench.strict_sweep [--data ../shared/data/v2v4real]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from trackenv.data.v2v4real import load_detection_folders, load_label_folder, read_seqmap
from trackenv.envs.rollout import run_batch
from trackenv.envs.track_data import env_data, pad_detections
from trackenv.metrics import evaluate
from trackenv.policy.actors import actor_config, load_actor
from trackenv.tracker import TrackerConfig

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "v2v4real"


def load_split(data: Path, split: str):
    seqmap = read_seqmap(data / "labels" / split / "seqmap.txt")
    folders = [data / "detections" / "pointpillars" / split / cav for cav in ("ego", "1")]
    loaded = load_detection_folders(folders, seqmap)
    batch = pad_detections([(e, loaded[e.name]) for e in seqmap])
    labels = load_label_folder(data / "labels" / split, seqmap)
    return seqmap, batch, labels


def score_setting(seqmap, batch, labels, config: TrackerConfig, *,
                  policy: str | None = None) -> tuple[float, float]:
    actor = None if policy is None else load_actor(policy)
    env = None if actor is None else actor_config(actor, config)
    tables, _ = run_batch(batch if env is None else env_data(batch, env),
                          config if env is None else env, policy=actor)
    tracks = {e.name: t for e, t in zip(seqmap, tables, strict=True)}
    strict = evaluate(tracks, labels, seqmap, protocol="strict")["AMOTA"]
    ref = evaluate(tracks, labels, seqmap, protocol="reference")["AMOTA"]
    return strict, ref


NC = {"emit_coasting": False}
FP3 = {"score_mode": "mean", "single_cav_factor": 0.6, **NC}
FP4 = {"score_mode": "max", "single_cav_factor": 0.7, "birth_score": 0.3, **NC}
POLICY = "checkpoints/v2v4real_supervised.pt"
VEL_Q = (0.01,) * 3
Q_SIZE = (1.0,) * 4 + (0.01,) * 3 + VEL_Q
Q_SMOOTH = (0.3,) * 4 + (0.01,) * 3 + VEL_Q
Q_YAW = (1.0,) * 3 + (0.1,) + (0.01,) * 3 + VEL_Q
SETTINGS: list[tuple[str, dict]] = [
    ("dmstrack (constant covariance)", {}),
    ("max, no coasting", {"score_mode": "max", **NC}),
    ("max, no coasting, single-CAV x0.7", {"score_mode": "max", "single_cav_factor": 0.7, **NC}),
    ("mean, no coasting, single-CAV x0.6",
     {"score_mode": "mean", "single_cav_factor": 0.6, **NC}),
    ("max, no coasting, single-CAV x0.7, birth >= 0.3",
     {"score_mode": "max", "single_cav_factor": 0.7, "birth_score": 0.3, **NC}),
    ("max, no coasting, single-CAV x0.7, birth >= 0.4",
     {"score_mode": "max", "single_cav_factor": 0.7, "birth_score": 0.4, **NC}),
    ("max, no coasting, single-CAV x0.5, birth >= 0.3",
     {"score_mode": "max", "single_cav_factor": 0.5, "birth_score": 0.3, **NC}),
    ("max, no coasting, single-CAV x0.7, birth >= 0.25",
     {"score_mode": "max", "single_cav_factor": 0.7, "birth_score": 0.25, **NC}),
    ("mean, no coasting, single-CAV x0.6, birth >= 0.3",
     {"score_mode": "mean", "single_cav_factor": 0.6, "birth_score": 0.3, **NC}),
    ("max, coasting, single-CAV x0.7, birth >= 0.3",
     {"score_mode": "max", "single_cav_factor": 0.7, "birth_score": 0.3}),
    ("#3 + Q size 0.01", {**FP3, "q_diag": Q_SIZE}),
    ("#3 + Q position/yaw 0.3, size 0.01", {**FP3, "q_diag": Q_SMOOTH}),
    ("#3 + Q yaw 0.1, size 0.01", {**FP3, "q_diag": Q_YAW}),
    ("#4 + learned covariance (supervised checkpoint)", {**FP4, "policy": POLICY}),
    ("dmstrack + learned covariance (supervised checkpoint)", {"policy": POLICY}),
]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--only", type=int, nargs="*", default=None, help="row indices to run")
    args = parser.parse_args(argv)
    seqmap, batch, labels = load_split(args.data, "train")
    base = TrackerConfig.preset("dmstrack")
    print("| # | setting | train strict AMOTA | train reference AMOTA | s |")
    print("|---|---|---|---|---|")
    for i, (name, overrides) in enumerate(SETTINGS):
        if args.only is not None and i not in args.only:
            continue
        start = time.perf_counter()
        overrides = dict(overrides)
        policy = overrides.pop("policy", None)
        strict, ref = score_setting(seqmap, batch, labels, dataclasses.replace(base, **overrides),
                                    policy=policy)
        print(f"| {i} | {name} | {100 * strict:.2f} | {100 * ref:.2f} |"
              f" {time.perf_counter() - start:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
