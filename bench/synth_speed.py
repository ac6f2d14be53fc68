"""Generation speed of the synthetic scenarios (CPU; repeat, other processes share the cores).

    .venv/bin/python -m bench.synth_speed [--repeats 3]

Times ``generate`` for one 1000-frame sequence, for 4 sequences x 250 frames and for the default
4 x 150, and ``write_scenario`` of the default scenario; prints the best and median of the
repeats in seconds.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from trackenv.data.synthetic import SynthConfig, generate, write_scenario


def timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cases = {
        "1 x 1000 frames": SynthConfig.default(sequences=1, frames=1000),
        "4 x 250 frames": SynthConfig.default(sequences=4, frames=250),
        "4 x 150 frames (default)": SynthConfig(),
    }
    for name, config in cases.items():
        t = timed(lambda config=config: generate(config, seed=0), args.repeats)
        print(f"generate {name:<26} best {min(t):6.2f} s  median {np.median(t):6.2f} s")
    scenario = generate(SynthConfig(), seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        t = timed(lambda: write_scenario(scenario, tmp), args.repeats)
    print(f"write_scenario default {'':<18} best {min(t):6.2f} s  median {np.median(t):6.2f} s")


if __name__ == "__main__":
    main()
