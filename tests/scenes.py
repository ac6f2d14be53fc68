"""Small generated detection tables shared by the CLI and link tests."""

from __future__ import annotations

import numpy as np

from trackenv.data.v2v4real import DetectionTable


def moving_cars(rng: np.random.Generator, n_frames: int, *, offset: float = 0.0
                ) -> DetectionTable:
    """Three cars 15 m apart driving +0.5 m per frame along ``x`` (``z = 10``), each detected
    with probability 0.8 per frame, 0.1 m noise, score 0.6; ``offset`` shifts every ``x``."""
    rows = []
    for f in range(n_frames):
        for o in range(3):
            if rng.random() < 0.2:
                continue
            x, z = 15.0 * o + 0.5 * f + offset + rng.normal(0, 0.1), 10.0 + rng.normal(0, 0.1)
            rows.append([f, 2, 0, 0, 0, 0, 0.6, 1.6, 1.9, 4.3, x, -1.0, z, 0.05, 0.0])
    v = np.asarray(rows, dtype=np.float64).reshape(-1, 15)
    return DetectionTable(v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6],
                          v[:, 6], v[:, 7:14], v[:, 14])
