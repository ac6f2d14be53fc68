"""The tuned constant covariance: the honest baseline of each learned-covariance table (issue 33).

One number, no network: the position standard deviation ``sigma`` (m) of every detection, ``P0``
and ``R`` of ``x, y, z`` set to ``sigma^2`` (the preset's other entries kept; the ``dmstrack``
preset's ``sigma`` is 1). It is chosen by a 1-D grid (``--grid``) on the HELD-OUT TRAIN part of
the table's learner config (:func:`learners.sets.load_eval_sets`: V2V4Real ``val_sequences``,
synthetic seed ``synth_seed + 1``; under the config's training ``link``), by the config's
``protocol`` AMOTA (ties: the other protocol's, then the ``sigma`` nearest 1). Then the
table's test setting is read ONCE with the chosen ``sigma`` (log it in ``docs/honesty-log.md``):

| table | config (``configs/``) | test |
|---|---|---|
| ``v2v4real`` | ``ppo_v2v4real.yaml`` | V2V4Real test (the results table's row) |
| ``link_v2v4real`` | ``ppo_link_v2v4real.yaml`` | V2V4Real test, latency x loss grid, link seed 0 |
| ``synthetic`` | ``ppo_synthetic.yaml`` | synthetic test seed 1000 |
| ``link_synthetic`` | ``ppo_link_synthetic.yaml`` | synthetic test seed 1000, the same grid |

::

    python -m bench.tuned_constant                       # every table: grid, choice, test rows
    python -m bench.tuned_constant --tables v2v4real --no-test   # the held-out grid only

Prints the held-out grid, the choice and Markdown rows (AMOTA % reference / strict).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import torch

from learners.pg_config import PGConfig
from learners.sets import EvalSet, load_eval_sets, track_policy
from trackenv.config_io import load_config
from trackenv.envs import functional as core
from trackenv.metrics import evaluate

REPO = Path(__file__).resolve().parents[1]
TABLES = {
    "v2v4real": "configs/ppo_v2v4real.yaml",
    "link_v2v4real": "configs/ppo_link_v2v4real.yaml",
    "synthetic": "configs/ppo_synthetic.yaml",
    "link_synthetic": "configs/ppo_link_synthetic.yaml",
}
GRID = tuple(round(0.1 * k, 1) for k in range(1, 31))  # sigma 0.1 .. 3.0 m
LATENCIES_MS, LOSSES = (0, 100, 200, 300), (0.0, 0.1, 0.3, 0.5)  # the README's link grids
ROW_KEYS = ("AMOTA", "AMOTP", "sAMOTA", "MOTA", "MT", "ML", "IDS", "FRAG")
PROTOCOLS = ("reference", "strict")
POS = 3  # x, y, z


def constant_config(env: core.EnvConfig, sigma: float) -> core.EnvConfig:
    """``env`` with its preset's position entries of ``P0`` and ``R`` set to ``sigma^2``."""
    base = env.tracker_config()
    p0 = (sigma * sigma,) * POS + base.p0_diag[POS:]
    r = (sigma * sigma,) * POS + base.r_diag[POS:]
    return dataclasses.replace(env, tracker=base.replace(p0_diag=p0, r_diag=r))


def metrics(es: EvalSet, env: core.EnvConfig) -> dict[str, dict]:
    """Both protocols' metrics of the constant covariance of ``env`` on ``es`` (whole
    sequences, the env's link)."""
    tables = track_policy(es, None, config=env)
    return {p: evaluate(tables, es.labels, list(es.seqmap), protocol=p) for p in PROTOCOLS}


def choose(config: PGConfig, held: EvalSet, grid, log=print) -> float:
    """The grid's ``sigma`` of the best held-out ``config.protocol`` AMOTA (module docstring)."""
    env = config.env_config()
    other = [p for p in PROTOCOLS if p != config.protocol][0]
    scores = {}
    for sigma in grid:
        m = metrics(held, constant_config(env, sigma))
        scores[sigma] = (m[config.protocol]["AMOTA"], m[other]["AMOTA"], -abs(sigma - 1.0))
        log(f"| {sigma:.1f} | {100 * m['reference']['AMOTA']:.2f} |"
            f" {100 * m['strict']['AMOTA']:.2f} |")
    return max(scores, key=scores.get)


def _link(env: core.EnvConfig, latency: float, loss: float) -> core.EnvConfig:
    """``env`` behind the README grids' link: fixed latency, Bernoulli loss, link seed 0."""
    return dataclasses.replace(env, latency_ms=float(latency), jitter_ms=0.0, packet_loss=loss,
                               loss_model="bernoulli", burst_length=1.0, link_seed=0)


def split_rows(table: str, config: PGConfig, test: EvalSet, sigma: float) -> list[str]:
    """The table's Markdown rows of the chosen ``sigma`` on its test setting."""
    env = constant_config(dataclasses.replace(config.env_config(), latency_ms=0.0,
                                              jitter_ms=0.0, packet_loss=0.0), sigma)
    name = f"tuned constant, position std {sigma:.1f} m"
    if not table.startswith("link"):
        m = metrics(test, env)
        rows = [f"| {name} | {p} | "
                + " | ".join(f"{100 * m[p][k]:.2f}" if k in ROW_KEYS[:6] else f"{m[p][k]:g}"
                             for k in ROW_KEYS) + " |" for p in PROTOCOLS]
        # the policy-gradient table's columns (docs/ablations.md): reference, strict, recall
        ref, strict = m["reference"], m["strict"]
        return rows + [f"| {name} | {100 * ref['AMOTA']:.2f} | {100 * strict['AMOTA']:.2f} |"
                       f" {100 * ref['Recall']:.2f} |"]
    rows = ["| latency | " + " | ".join(f"loss {100 * x:g} %" for x in LOSSES) + " |",
            "|---|" + "---|" * len(LOSSES)]
    for latency in LATENCIES_MS:
        cells = []
        for loss in LOSSES:
            m = metrics(test, _link(env, latency, loss))
            cells.append(f"{100 * m['reference']['AMOTA']:.2f} / {100 * m['strict']['AMOTA']:.2f}")
        rows.append(f"| {latency} ms | " + " | ".join(cells) + " |")
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tables", nargs="+", choices=sorted(TABLES), default=list(TABLES))
    parser.add_argument("--grid", type=float, nargs="+", default=list(GRID),
                        help="position stds sigma (m) tried on held-out train")
    parser.add_argument("--data-root", default=None,
                        help="V2V4Real folder (default: the configs' data.root)")
    parser.add_argument("--no-test", action="store_true",
                        help="only the held-out grid and the choice (reads no test data)")
    args = parser.parse_args(argv)
    if min(args.grid) <= 0:
        parser.error(f"--grid: position stds must be > 0, got {min(args.grid)}")
    torch.set_num_threads(1)
    for table in args.tables:
        config = load_config(REPO / TABLES[table], PGConfig)
        if args.data_root is not None and config.data.source == "v2v4real":
            config = dataclasses.replace(config, data=dataclasses.replace(config.data,
                                                                          root=args.data_root))
        _, held, test = load_eval_sets(config.data, test=not args.no_test)
        print(f"## {table} ({TABLES[table]}): held-out train, constant position std")
        print("| sigma (m) | reference | strict |\n|---|---|---|")
        sigma = choose(config, held, args.grid)
        print(f"chosen on held-out train: sigma = {sigma:.1f} m")
        if test is not None:
            print(f"test read {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC")
            print("\n".join(split_rows(table, config, test, sigma)))
        print(flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
