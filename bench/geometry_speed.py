"""Cost of one box pair in the overlap measures (not a test: timings are noisy on a shared machine).

    .venv/bin/python -m bench.geometry_speed [--boxes 60] [--repeat 5]

Random car-sized boxes (l 3-5 m, w 1.5-2 m, any yaw) in two layouts: spread over 80 m (almost
every pair's bounding circles apart: no intersection, two-bridge hull) and over 6 m (most pairs
may overlap: clipping and the monotone-chain hull). For every measure it prints nanoseconds per
pair of the compiled NumPy loop (``geometry.gathered``, what association runs), best of
``--repeat``. (The vectorized torch path it was once compared with is gone: nothing ran it.)
"""

from __future__ import annotations

import argparse
import math
import time
from functools import partial

import numpy as np

from trackenv import geometry

MEASURES = ("iou_bev", "giou_bev", "iou_3d", "giou_3d")
LAYOUTS = {"far (spread 80 m)": 40.0, "near (spread 6 m)": 3.0}


def _boxes(rng, n: int, spread: float) -> np.ndarray:
    b = np.zeros((n, 7))
    b[:, 0] = rng.uniform(-spread, spread, n)
    b[:, 2] = rng.uniform(-spread, spread, n)
    b[:, 1] = rng.uniform(-0.5, 0.5, n)
    b[:, 3] = rng.uniform(-math.pi, math.pi, n)
    b[:, 4] = rng.uniform(3.0, 5.0, n)
    b[:, 5] = rng.uniform(1.5, 2.0, n)
    b[:, 6] = rng.uniform(1.4, 1.8, n)
    return b


def _best_ns(fn, pairs: int, repeat: int, calls: int) -> float:
    fn()  # compile / warm up
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls)
    return best / pairs * 1e9


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--boxes", type=int, default=60, help="boxes per side (pairs: squared)")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    n = args.boxes
    ia, ib = np.repeat(np.arange(n), n), np.tile(np.arange(n), n)
    print(f"{n * n} pairs per call; ns per pair, best of {args.repeat}")
    for layout, spread in LAYOUTS.items():
        a, b = _boxes(rng, n, spread), _boxes(rng, n, spread)
        for name in MEASURES:
            compiled = _best_ns(partial(geometry.gathered, name, a, b, ia, ib),
                                n * n, args.repeat, calls=200)
            print(f"  {layout:<18} {name:<8} compiled numpy {compiled:8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
