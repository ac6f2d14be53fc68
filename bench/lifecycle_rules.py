"""Hand-written terminate rules behind a life-cycle config's tracker, on its held-out part.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.lifecycle_rules \\
        [--config configs/ppo_lifecycle_synthetic.yaml] [--taus 0.05 0.1 0.2] [--young 1 3]

Each rule terminates, at every frame, the live tracks whose output score of the frame before
(``track_score``) is below ``tau``, optionally only those with at most ``young`` hits (newborn
tracks: ``young 1``). It runs through the env's life-cycle actions (``core.rollout_tracks``) on
the held-out part of ``--config``'s data (never the test part) and prints strict and reference
AMOTA, MOTA, IDS and recall against the pass-through tracker: how much a terminate decision
can gain with the information the policy observes (docs/notes/lcppo.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import torch
from tensordict.nn import TensorDictModuleBase

from learners.ppo_lifecycle import LifecycleConfig
from learners.sets import load_eval_sets
from trackenv.config_io import load_config
from trackenv.envs import functional as core
from trackenv.envs.track_actions import TRACK_ACTION_DIM
from trackenv.metrics import evaluate
from trackenv.policy.covariance_network import ACTION_DIM
from trackenv.tracker.existence_model import EXISTENCE_FEATURES

_LOG_HITS = EXISTENCE_FEATURES.index("log_hits")


class TerminateBelow(TensorDictModuleBase):
    """Terminate the observed tracks with ``track_score < tau`` (and ``hits <= young``)."""

    def __init__(self, tau: float, young: int | None):
        super().__init__()
        self.tau, self.young = tau, young
        self.in_keys = ["track_features", "track_score", "track_mask", "det_mask"]
        self.out_keys = [("action", "residuals"), ("action", "track")]

    def forward(self, td):
        score = td["track_score"]
        kill = (score < self.tau) & td["track_mask"]
        if self.young is not None:
            kill &= torch.expm1(td["track_features"][..., _LOG_HITS]) <= self.young + 0.5
        track = torch.zeros(score.shape + (TRACK_ACTION_DIM,), dtype=score.dtype)
        track[..., 1] = torch.where(kill, 1.0, -1.0)
        td[("action", "residuals")] = torch.zeros(td["det_mask"].shape + (ACTION_DIM,),
                                                  dtype=score.dtype)
        td[("action", "track")] = track
        return td


def measure(es, config: LifecycleConfig, policy) -> str:
    env_cfg = dataclasses.replace(config.env_config(track_actions=policy is not None),
                                  window=None)
    with torch.no_grad():
        tables = core.rollout_tracks(es.data.to(env_cfg.torch_dtype), config=env_cfg,
                                     policy=policy)
    cells = []
    for protocol in ("strict", "reference"):
        m = evaluate(tables, es.labels, list(es.seqmap), protocol=protocol)
        cells.append(f"{100 * m['AMOTA']:.2f} | {100 * m['MOTA']:.2f} | {m['IDS']:.0f} |"
                     f" {100 * m['Recall']:.1f}")
    return " | ".join(cells)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/ppo_lifecycle_synthetic.yaml")
    parser.add_argument("--taus", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.3])
    parser.add_argument("--young", type=int, nargs="*", default=[1, 3],
                        help="hit limits (besides no limit)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    config = load_config(args.config, LifecycleConfig)
    _, val, _ = load_eval_sets(config.data)
    print(f"# {args.config}: held-out part, {len(val.seqmap)} sequences")
    print("| rule | strict AMOTA | MOTA | IDS | recall | reference AMOTA | MOTA | IDS | recall |")
    print("|---|---|---|---|---|---|---|---|---|")
    print(f"| pass-through | {measure(val, config, None)} |", flush=True)
    for young in [None, *args.young]:
        for tau in args.taus:
            name = f"score < {tau:g}" + ("" if young is None else f", hits <= {young}")
            print(f"| {name} | {measure(val, config, TerminateBelow(tau, young))} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
