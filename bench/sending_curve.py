"""AMOTA against bytes per frame of sending policies (issue 32; not a test).

    .venv/bin/python -m bench.sending_curve \
        --config configs/mappo_send_synthetic.yaml --part val \
        --policies all none unseen:2 --learned runs/mappo_send_s0/best_policy.pt ... \
        --budgets 1 2 4 8 16 none --json out.json

The data of a MAPPO config (``learners.mappo_send.send_sets``: its synthetic CAV count or
V2V4Real; ``--part`` train, val (held-out train) or test), each rule policy of ``--policies``
(``trackenv.envs.sending.send_policy``) and the learned policies ``--learned`` (one file per
training seed: their mean is reported, and each) under each per-agent byte budget of
``--budgets`` (boxes per agent and frame, ``none``: no budget; ``topk`` in ``--policies``: top-k
at each budget's ``k``).
Printed: policy, budget, bytes per frame (all agents), reference and strict AMOTA (%).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np
import torch

from learners.mappo_send import SendPPOConfig, evaluate_sending, send_sets
from trackenv.config_io import load_config
from trackenv.envs.send_env import send_data
from trackenv.envs.sending import BOX_BYTES, send_policy
from trackenv.policy.send_network import load_send_policy, numpy_policy


def _row(name, budget, results) -> dict:
    mean = {k: float(np.mean([r[k] for r in results])) for k in results[0]}
    return {"policy": name, "budget_boxes": budget, **mean,
            "per_seed": results if len(results) > 1 else None}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="a learners.mappo_send config")
    parser.add_argument("--part", choices=("train", "val", "test"), default="val")
    parser.add_argument("--policies", nargs="*", default=["all", "none"])
    parser.add_argument("--learned", nargs="*", default=[], help="policy files (training seeds)")
    parser.add_argument("--budgets", nargs="*", default=["none"])
    parser.add_argument("--num-cavs", type=int, default=None,
                        help="synthetic: CAVs per scenario instead of the config's")
    parser.add_argument("--json", default=None, help="write the rows here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    config = load_config(args.config, SendPPOConfig)
    if args.num_cavs is not None:
        config = dataclasses.replace(config, num_cavs=args.num_cavs)
    train, val, tst = send_sets(config, test=args.part == "test")
    es = {"train": train, "val": val, "test": tst}[args.part]
    env_cfg = dataclasses.replace(config.env_config(), window=None)
    sd = send_data(es.data, env_cfg)
    nets = [load_send_policy(f) for f in args.learned]
    rows = []
    for budget in args.budgets:
        boxes = None if budget == "none" else int(budget)
        send_cfg = dataclasses.replace(config.send, byte_budget=None if boxes is None
                                       else boxes * BOX_BYTES)
        runs = [(spec, [send_policy(spec)]) for spec in args.policies if spec != "topk"]
        if boxes is not None and "topk" in args.policies:  # top-k at the budget's k
            runs.append((f"topk:{boxes}", [send_policy(f"topk:{boxes}")]))
        if nets:  # under a budget the agent sends its highest-logit boxes that fit
            runs.append(("learned", [numpy_policy(n, boxes) for n in nets]))
        for name, policies in runs:
            t0 = time.perf_counter()
            results = [evaluate_sending(es, p, config=env_cfg, send_config=send_cfg, sd=sd)
                       for p in policies]
            row = _row(name, boxes, results)
            rows.append(row)
            print(f"{name:>12} budget {str(boxes):>4}: {row['bytes_per_frame']:8.1f} B/frame"
                  f"  reference {100 * row['reference']:6.2f}  strict {100 * row['strict']:6.2f}"
                  f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"config": args.config, "part": args.part, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
