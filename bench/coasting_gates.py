"""How well does a score tell the true coasting boxes from the false ones? V2V4Real TRAIN split.

Behind a life cycle (``--overrides``, e.g. ``{"max_age": 3}``) the coasting rows (tracks not
updated in the frame) are labelled true / false positives as :func:`learners.existence.tp_labels`
does; for each score, computed online per row, the table gives the AUC (true above false) and
the share of the false coasting rows a gate ``score >= tau`` removes when ``tau`` keeps 98 /
95 / 90 % of the true ones (``tau`` chosen on all rows: an optimistic bound for a gate):

- ``confidence``: the last matched detection's score (the bank's ``score``, ``score_mode``
  last);
- ``polymot 0.7``: Poly-MOT's decayed confidence ``s 0.7^k`` after ``k`` coasting frames;
- ``cbmot 0.1``: CBMOT's refined confidence (:func:`existence_explore.confidence_states`);
- ``existence``: the shipped recipe's probability, each fold's model fitted on the other fold
  (as the ``base`` rows of :mod:`bench.existence_explore`).

Only the train split is read; tracked rows are cached as :mod:`bench.existence_explore`
caches them::

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.coasting_gates \\
        --cache /tmp/f1-cache --overrides '{"max_age": 3}'
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np
import torch

from bench.existence_explore import cached_track_data, confidence_states, scores
from learners.existence import ExistenceConfig
from trackenv.config_io import load_config


def auc(true: np.ndarray, false: np.ndarray) -> float:
    """P(a true row's score > a false row's), ties counted half (Mann-Whitney)."""
    values = np.concatenate([true, false])
    ranks = np.empty(len(values))
    order = np.argsort(values, kind="mergesort")
    sorted_v = values[order]
    start = np.r_[0, np.flatnonzero(np.diff(sorted_v)) + 1]
    end = np.r_[start[1:], len(values)]
    for s, e in zip(start, end, strict=True):  # average ranks of ties
        ranks[order[s:e]] = (s + e + 1) / 2.0
    return float((ranks[:len(true)].sum() - len(true) * (len(true) + 1) / 2)
                 / (len(true) * len(false)))


def gate_rows(name, true, false, keeps=(0.98, 0.95, 0.90)) -> str:
    cells = []
    for keep in keeps:
        tau = np.quantile(true, 1.0 - keep)
        cells.append(f"{100 * (false < tau).mean():.1f}")
    return f"| {name} | {auc(true, false):.3f} | " + " | ".join(cells) + " |"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/existence_v2v4real.yaml")
    parser.add_argument("--overrides", default='{"max_age": 3}')
    parser.add_argument("--cache", default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    base = load_config(args.config, ExistenceConfig)
    config = dataclasses.replace(base, overrides={**base.overrides, **json.loads(args.overrides)})
    data = cached_track_data(config, cache=args.cache)
    _, _, names, tables, phis, tp = data
    prob = {}
    for k in range(2):
        held = [n for i, n in enumerate(names) if i % 2 == k]
        prob.update(scores("base", data, config, held, [n for n in names if n not in held]))
    rows = {"confidence": [], "polymot 0.7": [], "cbmot 0.1": [], "existence": []}
    label = []
    for n in names:
        coast = phis[n][:, 4] > 0
        states = confidence_states(tables[n], phis[n])
        rows["confidence"].append(phis[n][coast, 0])
        rows["cbmot 0.1"].append(states[coast, 0])
        rows["polymot 0.7"].append(states[coast, 1])
        rows["existence"].append(np.asarray(prob[n])[coast])
        label.append(tp[n][coast])
    label = np.concatenate(label)
    print(f"# overrides {config.overrides}: {label.sum()} true, {(~label).sum()} false coasting"
          " rows")
    print("| score | AUC | false removed at 98 % true kept | 95 % | 90 % |")
    print("|---|---|---|---|---|")
    for name, parts in rows.items():
        v = np.concatenate(parts)
        print(gate_rows(name, v[label], v[~label]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
