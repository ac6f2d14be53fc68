"""The motion models (``TrackerConfig.motion_model``) on synthetic turning / braking traffic and
on V2V4Real's train split (``docs/motion-models.md``). The decision rule, written before any
read:

1. **Choose on train.** For each model, a small grid of its process noise (``Q`` of the
   positions ``q_p``, of the shared velocity entries ``q_v`` = ``q_diag[7:10]``, and the
   model's other entries ``motion_q``) is tracked on the ``train`` split of the synthetic seeds
   ``--train-seeds`` (``manoeuvres`` scenario, the ``dmstrack`` preset, ego-motion compensation
   from the receiver's poses); the setting with the best pooled ``reference`` AMOTA (ties:
   ``strict``) is the model's finished configuration (``--grid``; written to ``--chosen``).
2. **Read test once.** Each finished configuration is tracked once on the ``test`` split of
   the seeds ``--test-seeds`` (never used before) and reported: AMOTA reference and strict,
   MOTA, IDS, pooled over the seeds' sequences, and the seed-wise mean and minimum of the
   reference AMOTA (``--test``). A model "gains" where its pooled reference AMOTA is above
   ``cv``'s and its seed-wise minimum is not below ``cv``'s.
3. **V2V4Real, train only.** Each model with its defaults and with its synthetic choice,
   tracked on the 32 V2V4Real ``train`` sequences (no poses, so no ego-motion compensation;
   the shipped life cycle of ``configs/existence_v2v4real.yaml``, ``min_hits 0``, without an
   existence model; nothing chosen on these sequences), pooled and per held-out fold of
   ``docs/accuracy.md`` (sequence ``i`` in fold ``i % 2``) (``--v2v4real``). The V2V4Real
   test split is never read here.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.motion_models --grid
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.motion_models --test
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.motion_models --v2v4real
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

import numpy as np

from trackenv.data import synthetic
from trackenv.data.v2v4real import load_label_folder, read_seqmap
from trackenv.envs import functional as core
from trackenv.envs import tracking_runs
from trackenv.metrics import evaluate
from trackenv.tracker import TrackerConfig
from trackenv.tracker.motion_models import MOTION_MODELS, motion_model

V2V = Path("../shared/data/v2v4real")
CHOSEN = Path("bench/motion_models_chosen.json")
KEYS = ("AMOTA", "MOTA", "IDS")
V2V_LIFE_CYCLE = {"min_hits": 0}  # configs/existence_v2v4real.yaml's overrides


def grid(name: str) -> list[dict]:
    """The settings tried for model ``name``: overrides of the ``dmstrack`` preset."""
    base = TrackerConfig.preset("dmstrack")
    rows = []
    for q_p in (1.0, 0.1):
        for q_v in ((0.1, 0.01, 0.001) if name == "cv" else (0.01, 0.001)):
            q_diag = [q_p] * 3 + list(base.q_diag[3:7]) + [q_v] * 3
            if name == "cv":
                rows.append({"q_diag": q_diag})
                continue
            for q_m in (1e-5, 1e-4, 1e-3):
                rows.append({"motion_model": name, "q_diag": q_diag,
                             "motion_q": [q_m] * motion_model(name).extra})
    return rows


@functools.cache
def scenario(seed: int, split: str, name: str):
    """One seed's synthetic scenario (generated once per run of this script)."""
    return synthetic.generate(synthetic.SynthConfig.default(scenario=name), seed=seed,
                              split=split)


def _pooled(scenarios: list) -> tuple[dict, list]:
    """Labels and sequence map of several scenarios as one run (names prefixed by the seed)."""
    labels, seqmap = {}, []
    for sc in scenarios:
        for entry, seq in zip(sc.seqmap, sc.sequences, strict=True):
            name = f"{sc.seed}_{entry.name}"
            labels[name] = seq.labels
            seqmap.append(type(entry)(name, entry.first, entry.last))
    return labels, seqmap


def _metrics(tracks: dict, labels: dict, seqmap: list) -> dict:
    out = {}
    for protocol in ("reference", "strict"):
        m = evaluate(tracks, labels, seqmap, protocol=protocol)
        out.update({f"{k} {protocol}": m[k] for k in KEYS})
    return out


def track_synthetic(overrides: dict, seeds, split: str, name: str, *, per_seed=False) -> dict:
    """Pooled metrics of one setting (and, ``per_seed``, each seed's reference AMOTA)."""
    env = core.EnvConfig(tracker=TrackerConfig.preset("dmstrack", **overrides), ego_motion=True)
    tracks, scenarios, seed_amota = {}, [], []
    for seed in seeds:
        sc = scenario(seed, split, name)
        result = core.rollout_tracks(core.from_scenario(sc), config=env)
        named = {f"{seed}_{k}": v for k, v in result.items()}
        if per_seed:
            seed_amota.append(evaluate(named, *_pooled([sc]))["AMOTA"])
        tracks.update(named)
        scenarios.append(sc)
    out = _metrics(tracks, *_pooled(scenarios))
    return {**out, "seed AMOTA reference": seed_amota} if per_seed else out


def track_v2v4real(overrides: dict) -> dict:
    """Metrics of one setting on the V2V4Real train split: the 32 sequences pooled, then each
    fold (``i % 2``) alone (``fold0 AMOTA strict`` ...)."""
    det = V2V / "detections" / "pointpillars" / "train"
    seqmap = read_seqmap(V2V / "labels" / "train" / "seqmap.txt")
    config = TrackerConfig.preset("dmstrack", **{**V2V_LIFE_CYCLE, **overrides})
    run = tracking_runs.track_sequences([det / "ego", det / "1"], seqmap, config)
    labels = load_label_folder(V2V / "labels" / "train", seqmap)
    out = _metrics(run.tables, labels, seqmap)
    for k in range(2):
        held = [e for i, e in enumerate(seqmap) if i % 2 == k]
        fold = _metrics({e.name: run.tables[e.name] for e in held}, labels, held)
        out.update({f"fold{k} {key}": v for key, v in fold.items()})
    return out


def heading_alignment(min_step: float = 0.5) -> dict:
    """How far the V2V4Real train labels move along their heading in the receiver's frame
    (the files have no poses): over consecutive frames of one track that move ``> min_step`` m,
    ``c = cos`` of the angle between the ground-plane step and the heading ``(cos ry, sin ry)``
    (the turning models move along it; constant velocity moves any way)."""
    seqmap = read_seqmap(V2V / "labels" / "train" / "seqmap.txt")
    c = []
    for table in load_label_folder(V2V / "labels" / "train", seqmap).values():
        for tid in np.unique(table.track_id):
            rows = np.flatnonzero(table.track_id == tid)
            rows = rows[np.argsort(table.frame[rows])]
            box = table.box3d[rows]  # file order: h w l x y z ry
            step = np.diff(table.frame[rows]) == 1
            dx, dz = np.diff(box[:, 3])[step], np.diff(box[:, 5])[step]
            ry, dist = box[:-1, 6][step], np.hypot(dx, dz)
            keep = dist > min_step
            c.append((dx * np.cos(ry) + dz * np.sin(ry))[keep] / dist[keep])
    c = np.concatenate(c)
    return {"steps": len(c), "|c| > 0.9": float(np.mean(np.abs(c) > 0.9)),
            "|c| < 0.5": float(np.mean(np.abs(c) < 0.5)), "c < 0": float(np.mean(c < 0))}


def _row(name: str, overrides: dict, m: dict) -> str:
    q = overrides.get("motion_q", ["-"])[0]
    q_diag = overrides.get("q_diag", TrackerConfig().q_diag)
    cells = [name, str(q_diag[0]), str(q_diag[7]), str(q)]
    for p in ("reference", "strict"):
        cell = f"{100 * m[f'AMOTA {p}']:.2f}"
        if f"fold0 AMOTA {p}" in m:
            cell += f" ({100 * m[f'fold0 AMOTA {p}']:.2f} / {100 * m[f'fold1 AMOTA {p}']:.2f})"
        cells.append(cell)
    cells += [f"{100 * m[f'MOTA {p}']:.2f}" for p in ("reference", "strict")]
    cells += [str(m[f"IDS {p}"]) for p in ("reference", "strict")]
    if "seed AMOTA reference" in m:
        seeds = m["seed AMOTA reference"]
        cells += [f"{100 * sum(seeds) / len(seeds):.2f}", f"{100 * min(seeds):.2f}"]
    return "| " + " | ".join(cells) + " |"


HEADER = ("| model | q_p | q_v | motion_q | AMOTA ref | AMOTA strict | MOTA ref | MOTA strict"
          " | IDS ref | IDS strict |", "|---|---|---|---|---|---|---|---|---|---|")


def run_grid(args, chosen: dict) -> None:
    """Step 1: every model's grid on the train seeds; the best setting into ``chosen``."""
    print(*HEADER, sep="\n")
    for name in args.models:
        best = None
        for overrides in grid(name):
            start = time.perf_counter()
            m = track_synthetic(overrides, args.train_seeds, "train", args.scenario)
            print(_row(name, overrides, m), f"({time.perf_counter() - start:.0f} s)", flush=True)
            key = (m["AMOTA reference"], m["AMOTA strict"])
            if best is None or key > best[0]:
                best = (key, overrides)
        chosen[name] = best[1]
        Path(args.chosen).write_text(json.dumps(chosen, indent=1) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", action="store_true", help="step 1: the grid on train seeds")
    parser.add_argument("--test", action="store_true", help="step 2: chosen settings on test")
    parser.add_argument("--v2v4real", action="store_true", help="step 3: V2V4Real train split")
    parser.add_argument("--scenario", default="manoeuvres", choices=synthetic.SCENARIOS)
    parser.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--test-seeds", type=int, nargs="+", default=[100, 101, 102, 103, 104])
    parser.add_argument("--models", nargs="+", default=list(MOTION_MODELS))
    parser.add_argument("--chosen", default=str(CHOSEN))
    parser.add_argument("--rows", nargs="+", default=["defaults", "chosen"],
                        choices=["defaults", "chosen"], help="step 3's rows of each model")
    args = parser.parse_args()
    chosen = json.loads(Path(args.chosen).read_text()) if Path(args.chosen).is_file() else {}
    if args.grid:
        run_grid(args, chosen)
    if args.test:
        print(HEADER[0] + " seed mean ref | seed min ref |", HEADER[1] + "---|---|", sep="\n")
        for name in args.models:
            m = track_synthetic(chosen[name], args.test_seeds, "test", args.scenario,
                                per_seed=True)
            print(_row(name, chosen[name], m), flush=True)
    if args.v2v4real:
        print("V2V4Real train labels, steps along the heading:", heading_alignment())
        print(*HEADER, sep="\n")
        for name in args.models:
            rows = {"defaults": {} if name == "cv" else {"motion_model": name},
                    "chosen": chosen.get(name)}
            for row in args.rows:
                print(_row(name, rows[row], track_v2v4real(rows[row])), row, flush=True)


if __name__ == "__main__":
    main()
