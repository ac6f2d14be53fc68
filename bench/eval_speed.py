"""Time the evaluation of the three reference runs (V2V4Real test split), both protocols.

Usage: ``.venv/bin/python -m bench.eval_speed [--repeat N] [--data DIR]``. Prints, per run, the
time to read the result files, to prepare the run (3D IoUs of all same-frame pairs) and to sweep
the thresholds under each protocol, best of ``N`` repeats (the machine is shared: timings are
noisy). The published script takes about 11 minutes per run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from trackenv.data.v2v4real import load_label_folder, read_seqmap
from trackenv.metrics import load_track_folder
from trackenv.metrics.clear import PROTOCOLS, EvalParams, prepare_run
from trackenv.metrics.recall_sweep import sweep

RUNS = ("cobevt_ab3dmot", "late_fusion_ab3dmot", "multisensor_constant_cov")
DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "v2v4real"


def best_time(func, repeat: int):
    times, value = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        value = func()
        times.append(time.perf_counter() - start)
    return min(times), value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    args = parser.parse_args()
    seqmap = read_seqmap(args.data / "labels" / "test" / "seqmap.txt")
    t_labels, labels = best_time(
        lambda: load_label_folder(args.data / "labels" / "test", seqmap), args.repeat)
    print(f"read labels: {t_labels:.3f} s")
    params = EvalParams()
    print(f"{'run':28s} {'read':>6s} {'prepare':>8s} {'ref sweep':>10s} {'strict sweep':>13s}"
          f" {'end to end':>11s}  (seconds, best of {args.repeat}; end to end = read labels"
          f" + read + prepare + slower sweep)")
    for name in RUNS:
        folder = args.data / "reference" / "tracks" / name
        t_read, tracks = best_time(lambda f=folder: load_track_folder(f, seqmap), args.repeat)
        t_prep, run = best_time(lambda t=tracks: prepare_run(t, labels, seqmap, params),
                                args.repeat)
        sweeps = {}
        for protocol in ("reference", "strict"):
            sweeps[protocol], _ = best_time(
                lambda p=protocol, r=run: sweep(r, PROTOCOLS[p], params), args.repeat)
        end_to_end = t_labels + t_read + t_prep + max(sweeps.values())
        print(f"{name:28s} {t_read:6.3f} {t_prep:8.3f} {sweeps['reference']:10.3f} "
              f"{sweeps['strict']:13.3f} {end_to_end:11.3f}")


if __name__ == "__main__":
    main()
