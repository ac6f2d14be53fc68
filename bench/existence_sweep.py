"""Which tracker settings behind the learned existence score? A sweep on the V2V4Real TRAIN split.

For each setting of the life cycle (``min_hits``, ``max_age``) it runs
:func:`learners.existence.run` with the model of ``configs/existence_v2v4real.yaml`` and prints
the 2-fold held-out ``strict`` and ``reference`` AMOTA before (detection score as track score)
and after the existence score (``min_hits`` 1 outputs the same boxes as 0: a live track has at
least one hit). Only the train split is read::

    .venv/bin/python -m bench.existence_sweep [--config configs/existence_v2v4real.yaml]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from learners.existence import ExistenceConfig, run
from trackenv.config_io import load_config

SETTINGS = [
    {"min_hits": 3, "max_age": 2},
    {"min_hits": 0, "max_age": 2},
    {"min_hits": 0, "max_age": 3},
    {"min_hits": 0, "max_age": 4},
]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/existence_v2v4real.yaml")
    args = parser.parse_args(argv)
    base = load_config(args.config, ExistenceConfig)
    print("| min_hits | max_age | strict held-out (fold 0, fold 1) | reference held-out |")
    print("|---|---|---|---|")
    for setting in SETTINGS:
        config = dataclasses.replace(base, overrides={**base.overrides, **setting})
        folds = run(config, log=lambda _: None)["fit"]["folds"]
        cells = []
        for protocol in ("strict", "reference"):
            cells.append(", ".join(f"{100 * f['before'][protocol]:.2f} -> "
                                   f"{100 * f['after'][protocol]:.2f}" for f in folds))
        print(f"| {setting['min_hits']} | {setting['max_age']} | {cells[0]} | {cells[1]} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
