"""Constant vs oracle covariance on the default synthetic scenario, several seeds.

    .venv/bin/python -m bench.synth_oracle [--seeds 0 1 2 3] [--split test]

For each seed: the default scenario (4 sequences x 150 frames, 2 CAVs), the ``dmstrack`` tracker
with constant covariance (residuals 0) and with the oracle (each detection's true noise std,
:func:`trackenv.data.synthetic.oracle_residual_fn`), evaluated under ``reference`` and
``strict``. Prints AMOTA and recall per seed, the gain and its minimum over the seeds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from trackenv.data.synthetic import SynthConfig, generate, oracle_residual_fn
from trackenv.envs.rollout import run_batch
from trackenv.envs.track_data import pad_detections
from trackenv.metrics import evaluate
from trackenv.tracker import TrackerConfig


def track(scenario, residual_fn):
    batch = pad_detections([(e, list(s.detections)) for e, s in
                            zip(scenario.seqmap, scenario.sequences, strict=True)])
    tables, _ = run_batch(batch, TrackerConfig.preset("dmstrack"), residual_fn=residual_fn)
    return {e.name: t for e, t in zip(scenario.seqmap, tables, strict=True)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    parser.add_argument("--split", default="test")
    args = parser.parse_args()
    print(f"{'seed':>4} {'const':>7} {'oracle':>7} {'gain':>6} | {'recall c':>8} {'recall o':>8}"
          f" | {'strict c':>8} {'strict o':>8}  (AMOTA %, reference unless marked strict)")
    gains = []
    for seed in args.seeds:
        start = time.perf_counter()
        scenario = generate(SynthConfig(), seed=seed, split=args.split)
        row = {}
        for name, fn in (("constant", None), ("oracle", oracle_residual_fn(scenario))):
            tracks = track(scenario, fn)
            ref = evaluate(tracks, scenario.labels, scenario.seqmap, protocol="reference")
            strict = evaluate(tracks, scenario.labels, scenario.seqmap, protocol="strict")
            row[name] = (100 * ref["AMOTA"], 100 * ref["Recall"], 100 * strict["AMOTA"])
        gain = row["oracle"][0] - row["constant"][0]
        gains.append(gain)
        print(f"{seed:>4} {row['constant'][0]:7.2f} {row['oracle'][0]:7.2f} {gain:+6.2f} |"
              f" {row['constant'][1]:8.2f} {row['oracle'][1]:8.2f} |"
              f" {row['constant'][2]:8.2f} {row['oracle'][2]:8.2f}"
              f"  ({time.perf_counter() - start:.0f} s)", flush=True)
    print(f"gain (reference AMOTA points): mean {np.mean(gains):+.2f}, min {np.min(gains):+.2f}"
          f" over {len(gains)} seeds")


if __name__ == "__main__":
    main()
