"""Supervised vs REINFORCE vs PPO: AMOTA on the reported split, training wall time, env steps.

Every policy is tracked through the env's own tracker (:func:`learners.pg_common.track_policy`,
whole sequences, deterministic action) and evaluated under ``reference`` and ``strict``:
synthetic rows on the held-out test seeds of ``configs/ppo_synthetic.yaml`` (with the constant
and oracle covariance and the share of the constant-to-oracle gap each closes), V2V4Real rows on
the test split (trained on TRAIN only). Training cost comes from each run's files: a learner
checkpoint ``last.pt`` (``env_steps``, ``wall``) or a supervised ``log.json`` (seconds summed;
env steps = training frames x epochs, the frames one pass of the filter tracks). CPU timings on
a shared 2-core machine: noisy.

Usage::

    .venv/bin/python -m bench.pg_compare --syn supervised=runs/syn ppo=runs/ppo_synthetic \\
        reinforce=runs/reinforce_synthetic --v2v supervised=runs/s3 ppo=runs/ppo_v2v4real
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from learners.common import read_checkpoint
from learners.pg_common import PGConfig, load_sets, track_policy
from trackenv.config_io import load_config
from trackenv.metrics import evaluate
from trackenv.policy.covariance_network import load_policy

PROTOCOLS = ("reference", "strict")


def _cost(run_dir: Path, train_frames: int) -> tuple[float, int]:
    """``(wall seconds, env steps)`` of a run folder (PG ``last.pt`` or supervised log;
    ``train_frames``: frames of one supervised epoch unless its config says otherwise)."""
    last = run_dir / "last.pt"
    payload = read_checkpoint(last) if last.is_file() else None
    extra = payload["extra"] if payload else {}
    if "env_steps" in extra:
        return float(extra["wall"]), int(extra["env_steps"])
    data = extra.get("config", {}).get("data", {})
    if data.get("source") == "synthetic":
        train_frames = int(data["synth_sequences"]) * int(data["synth_frames"])
    log = json.loads((run_dir / "log.json").read_text())
    epochs = max(r["epoch"] for r in log)
    wall = sum(float(r.get("seconds", 0.0)) + float(r.get("val_seconds", 0.0)) for r in log)
    return wall, epochs * train_frames


def _metrics(es, tables) -> dict:
    return {p: evaluate(tables, es.labels, list(es.seqmap), protocol=p) for p in PROTOCOLS}


def compare(config_path: str, runs: dict[str, str]) -> list[dict]:
    """Rows ``{method, amota_<protocol>, recall_reference, wall, env_steps, gap}``."""
    config = load_config(config_path, PGConfig)
    train, _, test = load_sets(config.data, test=True)
    frames = int(train.length.sum())
    env_cfg = config.env_config()
    rows = [{"method": "constant", **_metrics(test, track_policy(test, None, config=env_cfg))}]
    if test.oracle is not None:
        rows.append({"method": "oracle",
                     **_metrics(test, track_policy(test, None, config=env_cfg, oracle=True))})
    for method, folder in runs.items():
        folder = Path(folder)
        policy = folder / "best_policy.pt"
        scale = float(torch.load(policy, weights_only=True)["action_scale"])
        tables = track_policy(test, load_policy(policy), config=config.env_config(scale))
        wall, steps = _cost(folder, frames)
        rows.append({"method": method, **_metrics(test, tables), "wall": wall,
                     "env_steps": steps})
    const = rows[0]["reference"]["AMOTA"]
    oracle = rows[1]["reference"]["AMOTA"] if test.oracle is not None else None
    for r in rows:
        if oracle is not None and oracle != const:
            r["gap"] = (r["reference"]["AMOTA"] - const) / (oracle - const)
    return rows


def table(title: str, rows: list[dict]) -> str:
    lines = [f"### {title}", "",
             "| method | AMOTA (reference) | AMOTA (strict) | recall | gap closed | wall (s) "
             "| env steps |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        gap = f"{100 * r['gap']:.0f}%" if "gap" in r else "-"
        wall = f"{r['wall']:.0f}" if "wall" in r else "-"
        steps = str(r["env_steps"]) if "env_steps" in r else "-"
        lines.append(f"| {r['method']} | {r['reference']['AMOTA']:.4f} | "
                     f"{r['strict']['AMOTA']:.4f} | {r['reference']['Recall']:.4f} | {gap} | "
                     f"{wall} | {steps} |")
    return "\n".join(lines)


def _pairs(items) -> dict[str, str]:
    out = {}
    for item in items or ():
        name, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"expected METHOD=RUN_DIR, got {item!r}")
        out[name] = path
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--syn", nargs="*", metavar="METHOD=RUN_DIR", default=None)
    parser.add_argument("--v2v", nargs="*", metavar="METHOD=RUN_DIR", default=None)
    parser.add_argument("--syn-config", default="configs/ppo_synthetic.yaml")
    parser.add_argument("--v2v-config", default="configs/ppo_v2v4real.yaml")
    parser.add_argument("--json", default="", help="also write the rows to this file")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    out = {}
    if args.syn is not None:
        out["synthetic"] = compare(args.syn_config, _pairs(args.syn))
        print(table("synthetic default, test seeds", out["synthetic"]), flush=True)
    if args.v2v is not None:
        out["v2v4real"] = compare(args.v2v_config, _pairs(args.v2v))
        print(table("V2V4Real test split (trained on train)", out["v2v4real"]), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(
            out, indent=1, default=lambda v: float(v) if hasattr(v, "__float__") else str(v)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
