"""Small generated detection tables and hand-made frames shared by the tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trackenv.data.v2v4real import DetectionTable, SeqMapEntry, write_detections, write_seqmap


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


def one_car_folder(folder: Path, scores) -> Path:
    """A detection folder of one sequence ``0000`` with its ``seqmap.txt``: one car driving
    +0.5 m per frame along ``x`` (``z = 10``), one frame per score of ``scores``."""
    rows = [[f, 2, 0, 0, 0, 0, s, 1.6, 1.9, 4.3, 5.0 + 0.5 * f, -1.0, 10.0, 0.05, 0.0]
            for f, s in enumerate(scores)]
    v = np.asarray(rows, dtype=np.float64)
    write_detections(folder / "0000.txt", DetectionTable(
        v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6], v[:, 6], v[:, 7:14],
        v[:, 14]))
    write_seqmap(folder / "seqmap.txt", [SeqMapEntry("0000", 0, len(rows) - 1)])
    return folder


def two_cav_folders(root: Path, lengths) -> list[Path]:
    """Detection folders ``root/ego`` and ``root/1`` (a receiver and one CAV) of one sequence
    per frame count of ``lengths`` (``0000``, ``0001``, ...), :func:`moving_cars` with seed 0."""
    rng = np.random.default_rng(0)
    entries = [SeqMapEntry(f"{k:04d}", 0, n - 1) for k, n in enumerate(lengths)]
    folders = []
    for cav in ("ego", "1"):
        folder = root / cav
        for e in entries:
            write_detections(folder / f"{e.name}.txt", moving_cars(rng, e.num_frames))
        write_seqmap(folder / "seqmap.txt", entries)
        folders.append(folder)
    return folders


def random_frames(n_frames: int, n_env: int = 2, n_cav: int = 2, n_det: int = 4, seed: int = 0,
                  drift=(0.4, 0, 0, 0, 0, 0, 0)) -> list[tuple]:
    """Random frames ``(boxes (B, C, D, 7), score (B, C, D), mask (B, C, D))`` (numpy float64)
    of cars placed at random, each frame moved by ``t * drift`` (per box component) plus 0.05 m
    noise; score uniform in [0.2, 1), 80 % of the detections present."""
    rng = np.random.default_rng(seed)
    base = np.zeros((n_env, n_cav, n_det, 7))
    base[..., [0, 2]] = rng.uniform(-15, 15, (n_env, 1, n_det, 2))
    base[..., 1], base[..., 4:] = -1.0, (4.0, 2.0, 1.5)
    out = []
    for t in range(n_frames):
        boxes = base + np.multiply(t, drift) + rng.normal(0, 0.05, base.shape)
        out.append((boxes, rng.uniform(0.2, 1, base.shape[:-1]),
                    rng.random(base.shape[:-1]) > 0.2))
    return out


CAR = (4.0, 2.0, 1.5)  # l, w, h


def frame_inputs(dets_per_cav, n_det: int = 3, dtype=None):
    """``[[(x, z, score) or (x, y, z, score), ...] per CAV]`` -> the step's ``boxes (1, C, D,
    7)`` (yaw 0, size :data:`CAR`, ``y = -1`` unless given), ``score (1, C, D)``, ``mask``."""
    import torch

    dtype = dtype or torch.float64
    n_cav = len(dets_per_cav)
    boxes = torch.zeros(1, n_cav, n_det, 7, dtype=dtype)
    boxes[..., 4:] = 1.0
    score = torch.zeros(1, n_cav, n_det, dtype=dtype)
    mask = torch.zeros(1, n_cav, n_det, dtype=torch.bool)
    for c, dets in enumerate(dets_per_cav):
        for d, det in enumerate(dets):
            x, y, z, s = det if len(det) == 4 else (det[0], -1.0, det[1], det[2])
            boxes[0, c, d] = torch.tensor([x, y, z, 0.0, *CAR], dtype=dtype)
            score[0, c, d] = s
            mask[0, c, d] = True
    return boxes, score, mask


def run_frames(config, frames, n_det: int = 3):
    """Step ``frames`` (lists for :func:`frame_inputs`) from an empty state; returns the last
    state and every frame's output."""
    from trackenv import tracker

    state, outs = tracker.init_state(1, config), []
    for dets in frames:
        state, out = tracker.step(state, *frame_inputs(dets, n_det), config)
        outs.append(out)
    return state, outs


def emitted_scores(out) -> dict:
    """``{track_id: output score}`` of a frame's emitted tracks."""
    emit = out["emit"][0]
    return dict(zip(out["track_id"][0][emit].tolist(), out["score"][0][emit].tolist(),
                    strict=True))
