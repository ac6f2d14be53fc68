"""Ablation of the learned covariance on V2V4Real (the paper's table, without BEV and poses).

Every row trains on the V2V4Real train split (validation: the 5 held-out train sequences of the
config, which pick the epoch by recall), then tracks the test split once and evaluates it under
``reference`` and ``strict``. Rows (changes to ``configs/supervised_v2v4real.yaml``):

| row | network input / training |
|---|---|
| constant | no network (DMSTrack's constant-covariance row) |
| positional | the 18 positional values only (``use_extra: false``) |
| pos+score | positional + detection score (CAV one-hot blanked) |
| pos+score+cav | positional + score + sending CAV (the shipped configuration) |
| per-cav nets | as above, one network per CAV |
| gate 4 m | as above, loss gate 4 m (the released code) instead of 2 m |
| scale 3 | as above, residual scale 3 instead of 1 (variances up to 16 instead of 4) |
| NLL loss | per-detection Gaussian NLL of the detection error (scale 2), not DMSTrack's loss |
| NLL + P0 velocity fixed | as above, velocity part of ``P0`` kept at the default |

On V2V4Real the positional feature of CAV 1 has its local and pose parts marked unknown, so
even ``positional`` can tell the two CAVs apart; ``cav`` adds only the explicit one-hot.

    .venv/bin/python -m bench.ablation_v2v4real [--epochs 6] [--only positional,pos+score]
        [--runs runs/ablation] [--out bench/ablation_v2v4real.md]

Runs already in ``--runs`` are resumed (or reused when complete); ``--link NAME=DIR`` takes a
finished run directory for a row instead of training it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import torch

from learners.supervised import SupervisedConfig, load_data, report, train
from trackenv.config_io import load_config

BASE = "configs/supervised_v2v4real.yaml"
KEYS = ("AMOTA", "AMOTP", "sAMOTA", "MOTA", "MT", "ML", "Recall")


def _net(config, **changes):
    return dataclasses.replace(config, net=dataclasses.replace(config.net, **changes))


ROWS = {
    "constant": None,
    "positional": lambda c: _net(c, use_extra=False),
    "pos+score": lambda c: dataclasses.replace(c, blank_inputs=("cav",)),
    "pos+score+cav": lambda c: c,
    "per-cav nets": lambda c: _net(c, shared=False),
    "gate 4 m": lambda c: dataclasses.replace(c, gate=4.0),
    "scale 3": lambda c: dataclasses.replace(c, action_scale=3.0),
    "NLL loss": lambda c: dataclasses.replace(c, loss="nll", nll_batch=1024, action_scale=2.0),
    "NLL + P0 velocity fixed": lambda c: dataclasses.replace(
        c, loss="nll", nll_batch=1024, action_scale=2.0, learn_velocity=False),
}


def _cell(m: dict, key: str) -> str:
    return f"{100 * m[key]:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=BASE)
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--only", default="", help="comma-separated row names")
    parser.add_argument("--runs", default="runs/ablation")
    parser.add_argument("--link", action="append", default=[], metavar="NAME=DIR",
                        help="use the finished run DIR for row NAME")
    parser.add_argument("--out", default="bench/ablation_v2v4real.md")
    args = parser.parse_args()
    base = dataclasses.replace(load_config(args.config, SupervisedConfig), progress=False,
                               checkpoint="", epochs=args.epochs)
    torch.set_num_threads(base.threads)
    links = dict(item.split("=", 1) for item in args.link)
    names = [n for n in args.only.split(",") if n] or list(ROWS)
    unknown = sorted(set(names) - set(ROWS))
    if unknown:
        raise SystemExit(f"unknown row {unknown[0]!r}; rows: {', '.join(ROWS)}")
    data = load_data(base, test=True)  # the reported split: each run of this bench reads it
    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)

    def row_file(name: str) -> Path:
        return runs / f"{name.replace(' ', '_').replace(',', '')}.json"

    for name in names:
        t0 = time.perf_counter()
        if ROWS[name] is None:
            rows = report(base, None, data=data[2])
            result = {"test": rows["constant"], "epoch": 0}
        else:
            config = ROWS[name](base)
            run_dir = Path(links.get(name, Path(args.runs) / name.replace(" ", "_")))
            config = dataclasses.replace(config, out_dir=str(run_dir))
            if name not in links:
                train(config, resume=True, data=data, log=print)
            rows = report(config, run_dir / "best_policy.pt", data=data[2])
            best = torch.load(run_dir / "best_policy.pt", weights_only=True).get("epoch", 0)
            result = {"test": rows["learned"], "epoch": best, "run": str(run_dir)}
        row_file(name).write_text(json.dumps(result, indent=1, default=float) + "\n")
        print(f"{name}: done in {time.perf_counter() - t0:.0f} s")
    lines = [
        "| row | epoch | AMOTA ref | AMOTP ref | sAMOTA ref | MOTA ref | MT ref | ML ref "
        "| recall | AMOTA strict | MOTA strict |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in ROWS:
        if not row_file(name).is_file():
            continue
        result = json.loads(row_file(name).read_text())
        ref, strict = result["test"]["reference"], result["test"]["strict"]
        lines.append(f"| {name} | {result['epoch']} | "
                     + " | ".join(_cell(ref, k) for k in KEYS)
                     + f" | {_cell(strict, 'AMOTA')} | {_cell(strict, 'MOTA')} |")
    table = "\n".join(lines)
    Path(args.out).write_text(
        "V2V4Real test split, PointPillars ego + CAV 1, dmstrack preset; trained on train only; "
        "epoch = the one chosen by recall on 5 held-out train sequences (rows resumed or linked "
        "from runs of different lengths keep their own).\n\n"
        + table + "\n")
    print(table)


if __name__ == "__main__":
    main()
