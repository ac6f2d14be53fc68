"""Generated multi-class runs for the nuScenes metrics' tests (``test_metrics_nuscenes*.py``)."""

from __future__ import annotations

import numpy as np

from trackenv.data.v2v4real import SeqMapEntry, TrackTable

SIZES = {"Car": (1.6, 1.9, 4.3), "Pedestrian": (1.7, 0.6, 0.7), "Truck": (3.0, 2.5, 8.0),
         "Bus": (3.2, 2.8, 11.0), "Trailer": (3.5, 2.6, 10.0)}


def _table(rows: list[tuple]) -> TrackTable:
    """Rows ``(frame, id, type, box (7,), score)`` -> a TrackTable."""
    n = len(rows)
    return TrackTable(
        frame=np.array([r[0] for r in rows], dtype=np.int64),
        track_id=np.array([r[1] for r in rows], dtype=np.int64),
        type=np.array([r[2] for r in rows], dtype=object),
        truncation=np.zeros(n), occlusion=np.zeros(n), alpha=np.zeros(n),
        box2d=np.tile([0.0, 0.0, 100.0, 100.0], (n, 1)),
        box3d=np.array([r[3] for r in rows], dtype=np.float64).reshape(n, 7),
        score=np.array([r[4] for r in rows], dtype=np.float64),
    )


def _box(kind: str, x: float, z: float, ry: float) -> np.ndarray:
    h, w, length = SIZES[kind]
    return np.array([h, w, length, x, 1.0, z, ry])


def table(rows: list[tuple]) -> TrackTable:
    """Rows ``(frame, id, type, (x, y, z), score)`` -> a TrackTable (the type's box size)."""
    return _table([(f, i, kind, _box(kind, c[0], c[2], 0.0), score)
                   for f, i, kind, c, score in rows])


def _object_tracks(rng, kind, path, frames, next_id, tied):
    """Tracker rows following one object: misses, jitter, switches, gaps; -> rows, next id."""
    rows = []
    tid = next_id
    score = float(rng.choice([0.3, 0.5, 0.8])) if tied else float(rng.uniform(-1.0, 2.0))
    for f, (x, z) in zip(frames, path, strict=True):
        if rng.random() < 0.12:  # a switch: the track goes on under a new id
            tid += 1
            score = float(rng.choice([0.3, 0.5, 0.8])) if tied else float(rng.uniform(-1, 2))
        if rng.random() < 0.2:  # a missed frame (a gap the devkit fills in)
            continue
        sigma = 2.5 if rng.random() < 0.1 else 0.6  # sometimes beyond the 2 m gate
        box_score = score if tied else score + float(rng.normal(0, 0.2))
        rows.append((f, tid, kind, _box(kind, x + rng.normal(0, sigma), z + rng.normal(0, sigma),
                                        0.0), box_score))
    return rows, tid + 1


def _walking_pair(rng, entry, n_frames, gt_rows, trk_rows, next_id) -> int:
    """Two pedestrians 1.8 m apart and two tracks that jump between them: an object's last
    hypothesis is often another object's too (the first object in the frame keeps it)."""
    x0, z0 = rng.uniform(-5, 5), rng.uniform(2, 10)
    for f in range(entry.first, entry.first + n_frames):
        centres = [(x0 + 0.3 * (f - entry.first), z0 + dz) for dz in (0.0, 1.8)]
        for obj, (x, z) in zip((20, 21), centres, strict=True):
            gt_rows.append((f, obj, "Pedestrian", _box("Pedestrian", x, z, 0.0), -1.0))
        for hyp in (next_id, next_id + 1):
            x, z = centres[int(rng.integers(0, 2))]
            trk_rows.append((f, hyp, "Pedestrian", _box("Pedestrian", x + rng.normal(0, 0.3),
                                                        z + rng.uniform(-1.5, 1.5), 0.0), 0.6))
    return next_id + 2


def random_nusc_run(seed: int, n_seq: int = 3):
    """A seeded run of several classes: ``(tracks, labels, seqmap)``.

    Car, Pedestrian and Truck have ground truth and tracks (close objects, missed frames, id
    switches, fragments, jitter beyond the gate, false-positive tracks, two pedestrians whose
    tracks jump between them); Bus has tracks only,
    Trailer ground truth only; ground-truth tracks have gaps; the scores are tied (a few values)
    in some sequences, continuous and outside ``[0, 1]`` in others; frames at the end are empty.
    """
    rng = np.random.default_rng(seed)
    tracks, labels, seqmap = {}, {}, []
    for s in range(n_seq):
        first, n_frames = int(rng.integers(0, 3)), int(rng.integers(10, 18))
        entry = SeqMapEntry(f"{s:04d}", first, first + n_frames + 2)  # 3 empty frames at the end
        tied = bool(s % 2)
        gt_rows, trk_rows, next_id = [], [], 1000
        kinds = ["Car"] * 4 + ["Pedestrian"] * 3 + ["Truck"] * 2 + ["Trailer"]
        for obj, kind in enumerate(kinds):
            start = first + int(rng.integers(0, n_frames - 3))
            stop = min(first + n_frames, start + int(rng.integers(3, n_frames)))
            frames = list(range(start, stop))
            x0, z0 = rng.uniform(-8, 8), rng.uniform(0, 12)
            v = rng.normal(0, 0.6, size=2)
            path = [(x0 + v[0] * (f - start), z0 + v[1] * (f - start)) for f in frames]
            for f, (x, z) in zip(frames, path, strict=True):
                if 0 < f - start < len(frames) - 1 and rng.random() < 0.1:
                    continue  # a gap in the ground truth (the devkit fills it in)
                gt_rows.append((f, obj, kind, _box(kind, x, z, 0.3), -1.0))
            if kind != "Trailer" and rng.random() < 0.9:
                rows, next_id = _object_tracks(rng, kind, path, frames, next_id, tied)
                trk_rows += rows
        next_id = _walking_pair(rng, entry, n_frames, gt_rows, trk_rows, next_id)
        for kind in ["Car", "Pedestrian", "Bus", "Bus"]:  # false-positive tracks
            f0 = first + int(rng.integers(0, n_frames - 3))
            x0, z0 = rng.uniform(-8, 8), rng.uniform(0, 12)
            score = float(rng.choice([0.3, 0.5, 0.8])) if tied else float(rng.uniform(-1, 1))
            for f in range(f0, f0 + int(rng.integers(1, 4))):
                trk_rows.append((f, next_id, kind, _box(kind, x0 + 0.3 * (f - f0), z0, 0.0),
                                 score))
            next_id += 1
        trk_rows.sort(key=lambda r: r[0])
        tracks[entry.name], labels[entry.name] = _table(trk_rows), _table(gt_rows)
        seqmap.append(entry)
    return tracks, labels, seqmap
