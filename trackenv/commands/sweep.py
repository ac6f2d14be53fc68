"""``trackenv sweep``: one training run per seed as a Ray task, each evaluated on the test split.

``--config`` names the learner (:func:`learners.sweep_seed.infer_learner`: PPO / REINFORCE by its
``algorithm`` key, else supervised or existence by its schema); each seed ``N`` of ``--seeds``
trains into ``OUT/seed-N/`` exactly as the learner writes a run alone (``out_dir`` / ``out``
moved there, ``checkpoint`` cleared: nothing is written outside ``--out``), then its chosen policy
is evaluated on the test split under ``reference`` and ``strict``. ``OUT/summary.json`` holds
every seed's test metrics (fractions and counts, as ``trackenv eval --json``, with each
protocol's ``warnings``; all of them also listed under ``warnings`` and printed on stderr), the
mean and the sample standard deviation (``ddof = 1``; null with fewer than two finished seeds)
of each metric over the finished seeds, and each failed seed with its error; a table (percent)
is printed.

Ray: no ``--address`` starts a local instance sized to the machine and shuts it down;
``--address auto`` / ``ray://HOST:PORT`` joins a cluster
(:func:`trackenv.commands.ray_runs.ray_instance`).
Each seed's task reserves ``--cpus-per-run`` CPUs. A task whose worker dies (killed, node lost) is
retried up to ``--retries`` times and resumes from the ``last.pt`` of its folder (the learner's
``--resume``; ``resumed`` in the summary); a task that raises, or runs out of retries, is reported
as ``failed`` (exit status 1), never dropped. ``--out`` must be a new or empty folder (one whole
sweep); relative paths in the config are read from the current directory.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from trackenv.commands import exits_on_interrupt

HELP = "train one run per seed on Ray, evaluate each on the test split, write mean and std"
TABLE_METRICS = (("reference", "AMOTA"), ("reference", "sAMOTA"), ("reference", "MOTA"),
                 ("reference", "Recall"), ("strict", "AMOTA"), ("strict", "MOTA"))
PERCENT = 100.0
MAX_RETRIES, MAX_CPUS_PER_RUN = 100, 4096  # past these a value is a typo (Ray's own limits)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="learner config (YAML)")
    parser.add_argument("--seeds", type=int, nargs="+", required=True, metavar="N",
                        help="one run per seed")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="override config fields (dotted keys for nested ones; VALUE as YAML)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="new or empty folder: seed-N/ per run, summary.json")
    parser.add_argument("--address", default=None,
                        help="join this Ray cluster (auto, ray://HOST:PORT); default: start a"
                             " local instance")
    parser.add_argument("--retries", type=int, default=3,
                        help="retries of a seed whose worker died (default 3)")
    parser.add_argument("--cpus-per-run", type=float, default=1.0,
                        help="Ray CPUs reserved per seed (default 1)")


def check_out(out) -> Path:
    """``out`` as an absolute path; refused unless new or an empty folder."""
    out = Path(out).resolve()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"{out}: exists and is not an empty folder (--out is one whole sweep)")
    return out


def run_seed(learner: str, config, folder: str, cwd: str) -> dict:
    """The Ray task of one seed: train (resuming), then the test-split metrics."""
    from learners.sweep_seed import evaluate_on_test, train_seed

    if Path(cwd).is_dir():
        os.chdir(cwd)  # the config's relative paths
    resumed = (Path(folder) / "last.pt").is_file()
    start = time.perf_counter()
    chosen = train_seed(learner, config, log=lambda msg: print(f"seed {config.seed}: {msg}",
                                                               flush=True))
    train_seconds, start = time.perf_counter() - start, time.perf_counter()
    read_at = datetime.now(UTC).isoformat(timespec="seconds")
    test = evaluate_on_test(learner, config)
    return {"status": "ok", "resumed": resumed, **chosen, "train_seconds": train_seconds,
            "test_seconds": time.perf_counter() - start, "test_read_at": read_at, "test": test}


def _error_line(exc: BaseException) -> str:
    cause = getattr(exc, "cause", None)
    err = cause if isinstance(cause, BaseException) else exc
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}"


def _collect(ray, refs: dict) -> dict[int, dict]:
    """Each seed's result, or ``{"status": "failed", "error": ...}``, as they finish."""
    pending, results = {ref: seed for seed, ref in refs.items()}, {}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            seed = pending.pop(ref)
            try:
                results[seed] = ray.get(ref)
            except Exception as exc:  # raised, or out of retries: reported, never dropped
                results[seed] = {"status": "failed", "error": _error_line(exc)}
            r = results[seed]
            print(f"seed {seed}: {r['status']}" + (f" ({r['error']})" if "error" in r else ""),
                  flush=True)
    return results


def aggregate(results: dict[int, dict]) -> tuple[dict, dict]:
    """``(mean, std)`` ``{protocol: {metric: value}}`` over the finished seeds (``std`` with
    ``ddof = 1``, None below two seeds)."""
    ok = [r["test"] for r in results.values() if r["status"] == "ok"]
    mean, std = {}, {}
    for proto in (ok[0] if ok else {}):
        keys = [k for k in ok[0][proto] if all(isinstance(t[proto].get(k), int | float)
                                               for t in ok)]
        values = {k: [t[proto][k] for t in ok] for k in keys}
        mean[proto] = {k: math.fsum(v) / len(v) for k, v in values.items()}
        std[proto] = {k: math.sqrt(math.fsum((x - mean[proto][k]) ** 2 for x in v) / (len(v) - 1))
                      if len(v) > 1 else None for k, v in values.items()}
    return mean, std


def format_summary(summary: dict) -> str:
    """The printed table: one row per seed, then mean +- std (metrics in percent)."""
    head = ["seed", "status"] + [f"{p[:3]} {m}" for p, m in TABLE_METRICS]
    rows = [head]
    for seed, r in summary["runs"].items():
        if r["status"] != "ok":
            rows.append([seed, f"failed: {r['error']}"[:60]])
            continue
        rows.append([seed, "ok" + (" (resumed)" if r["resumed"] else "")]
                    + [f"{PERCENT * r['test'][p][m]:.2f}" for p, m in TABLE_METRICS])
    mean, std = summary["mean"], summary["std"]
    if mean:
        rows.append(["mean", f"{summary['finished']} seeds"]
                    + [f"{PERCENT * mean[p][m]:.2f}" + ("" if std[p][m] is None else
                                                        f" +- {PERCENT * std[p][m]:.2f}")
                       for p, m in TABLE_METRICS])
    widths = [max(len(row[i]) for row in rows if i < len(row)) for i in range(len(head))]
    lines = ["  ".join(c.rjust(w) if i > 1 else c.ljust(w)
                       for i, (c, w) in enumerate(zip(row, widths, strict=False)))
             for row in rows]
    return "\n".join(lines + [f"wall time {summary['wall_seconds']:.0f} s"])


def _write_json(path: Path, payload: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)


@exits_on_interrupt("sweep", "no summary.json written; --out holds the unfinished seed folders")
def run(args: argparse.Namespace) -> int:
    from learners.sweep_seed import seed_config
    from trackenv.commands.ray_runs import check_ray_address, ray_instance

    if len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0:
        raise ValueError(f"--seeds must be distinct and >= 0 ({args.seeds})")
    if not (0 <= args.retries <= MAX_RETRIES and 0 < args.cpus_per_run <= MAX_CPUS_PER_RUN):
        raise ValueError(f"need --retries in [0, {MAX_RETRIES}] and --cpus-per-run in (0,"
                         f" {MAX_CPUS_PER_RUN}] ({args.retries}, {args.cpus_per_run})")
    out = check_out(args.out)
    check_ray_address(args.address)  # before anything is written
    folders = {s: out / f"seed-{s}" for s in args.seeds}
    configs = {s: seed_config(args.config, args.set, s, folders[s]) for s in args.seeds}
    learner = configs[args.seeds[0]][0]
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with ray_instance(args.address, packages=("trackenv", "learners")) as ray:
        task = ray.remote(run_seed)
        refs = {s: task.options(num_cpus=args.cpus_per_run, max_retries=args.retries,
                                retry_exceptions=False, name=f"trackenv-sweep-seed-{s}")
                .remote(learner, configs[s][1], str(folders[s]), os.getcwd())
                for s in args.seeds}
        results = _collect(ray, refs)
    mean, std = aggregate(results)
    warnings = [f"seed {s} {p}: {line}" for s in args.seeds if results[s]["status"] == "ok"
                for p, m in results[s]["test"].items() for line in m.get("warnings", ())]
    for line in warnings:
        print(f"trackenv sweep: warning: {line}", file=sys.stderr)
    summary = {"config": str(args.config), "learner": learner, "set": list(args.set),
               "seeds": list(args.seeds), "address": args.address,
               "finished": sum(r["status"] == "ok" for r in results.values()),
               "failed": [s for s in args.seeds if results[s]["status"] != "ok"],
               "wall_seconds": time.perf_counter() - start, "warnings": warnings,
               "mean": mean, "std": std,
               "runs": {str(s): results[s] for s in args.seeds}}
    _write_json(out / "summary.json", summary)
    print(format_summary(summary))
    return 1 if summary["failed"] else 0
