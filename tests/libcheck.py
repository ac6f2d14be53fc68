"""Feeding py-motmetrics 1.4.0 and TrackEval 1.3.0 the same boxes and 3D IoUs as trackenv.

Both libraries get, per sequence and frame, the ground-truth and tracker ids and the matrix of
:func:`trackenv.metrics.iou_3d_matrix` (motmetrics as the distance ``1 - IoU``, ``nan`` outside
the CLEAR gate; TrackEval as the similarity). Used by ``test_metrics_identity.py`` and
``test_metrics_hota.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from trackenv.data.v2v4real import SeqMapEntry, TrackTable
from trackenv.metrics import iou_3d

mm = pytest.importorskip("motmetrics")
trackeval_metrics = pytest.importorskip("trackeval.metrics")


def score_filter(table: TrackTable, threshold: float) -> TrackTable:
    """The boxes of the tracks whose mean score (``math.fsum``) is at least ``threshold``."""
    keep = np.zeros(len(table), dtype=bool)
    for tid in np.unique(table.track_id):
        rows = table.track_id == tid
        keep[rows] = math.fsum(table.score[rows]) / rows.sum() >= threshold
    return TrackTable(**{k: getattr(table, k)[keep] for k in TrackTable.__dataclass_fields__})


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`iou_3d_matrix` of boxes ``(N, 7)``, ``(M, 7)``, skipping the pairs whose
    circumscribed ground circles are apart (IoU 0)."""
    out = np.zeros((a.shape[0], b.shape[0]))
    dist = np.hypot(a[:, None, 3] - b[None, :, 3], a[:, None, 5] - b[None, :, 5])
    reach = 0.5 * (np.hypot(a[:, 1], a[:, 2])[:, None] + np.hypot(b[:, 1], b[:, 2])[None, :])
    near = np.nonzero(dist <= reach + 1e-6)
    out[near] = iou_3d(a[near[0]], b[near[1]])
    return out


def frames(gt: TrackTable, trk: TrackTable, entry: SeqMapEntry) -> list:
    """Per frame of ``entry``: ``(gt ids, tracker ids, IoU matrix (n_gt, n_trk))``."""
    out = []
    for f in range(entry.first, entry.last + 1):
        g, t = gt.frame == f, trk.frame == f
        out.append((gt.track_id[g], trk.track_id[t], iou_matrix(gt.box3d[g], trk.box3d[t])))
    return out


def motmetrics_overall(runs: dict, iou_threshold: float) -> dict:
    """py-motmetrics' OVERALL row of ``runs = {seq: frames(...)}``."""
    accs = []
    for seq_frames in runs.values():
        acc = mm.MOTAccumulator(auto_id=True)
        for gid, tid, iou in seq_frames:
            dist = np.where(1.0 - iou <= 1.0 - iou_threshold, 1.0 - iou, np.nan)
            acc.update(gid.tolist(), tid.tolist(), dist)
        accs.append(acc)
    names = list(runs)
    summary = mm.metrics.create().compute_many(
        accs, names=names, generate_overall=True,
        metrics=["idf1", "idp", "idr", "num_false_positives", "num_misses", "num_detections",
                 "num_switches"],
    )
    return summary.loc["OVERALL"].to_dict()


def _trackeval_data(seq_frames: list) -> dict:
    """TrackEval's per-sequence ``data`` dict (ids renumbered ``0..n-1`` per sequence)."""
    gt_uniq = np.unique(np.concatenate([f[0] for f in seq_frames]))
    trk_uniq = np.unique(np.concatenate([f[1] for f in seq_frames]))
    data = {"gt_ids": [], "tracker_ids": [], "similarity_scores": [],
            "num_gt_dets": sum(f[0].size for f in seq_frames),
            "num_tracker_dets": sum(f[1].size for f in seq_frames),
            "num_gt_ids": gt_uniq.size, "num_tracker_ids": trk_uniq.size}
    for gid, tid, iou in seq_frames:
        data["gt_ids"].append(np.searchsorted(gt_uniq, gid))
        data["tracker_ids"].append(np.searchsorted(trk_uniq, tid))
        data["similarity_scores"].append(iou)
    return data


def trackeval_combined(runs: dict, iou_threshold: float) -> dict:
    """TrackEval's Identity and HOTA per sequence, then ``combine_sequences``; HOTA's array
    fields as the means over the alphas (TrackEval's summary)."""
    identity = trackeval_metrics.Identity({"THRESHOLD": iou_threshold, "PRINT_CONFIG": False})
    hota = trackeval_metrics.HOTA()
    per_id, per_hota = {}, {}
    for name, seq_frames in runs.items():
        data = _trackeval_data(seq_frames)
        per_id[name] = identity.eval_sequence(data)
        per_hota[name] = hota.eval_sequence(data)
    out = dict(identity.combine_sequences(per_id))
    combined = hota.combine_sequences(per_hota)
    out.update({k: float(np.mean(combined[k])) for k in ("HOTA", "DetA", "AssA", "LocA")})
    return out


def make_table(rows: list[dict]) -> TrackTable:
    """Rows ``dict(frame, id, box (7,), score)`` -> a TrackTable of Car boxes with tall 2D boxes
    (so neither protocol ignores an unmatched box)."""
    n = len(rows)
    return TrackTable(
        frame=np.array([r["frame"] for r in rows], dtype=np.int64),
        track_id=np.array([r["id"] for r in rows], dtype=np.int64),
        type=np.array(["Car"] * n, dtype=object),
        truncation=np.zeros(n), occlusion=np.zeros(n), alpha=np.zeros(n),
        box2d=np.tile([0.0, 0.0, 100.0, 100.0], (n, 1)),
        box3d=np.array([r["box"] for r in rows], dtype=np.float64).reshape(n, 7),
        score=np.array([r.get("score", -1.0) for r in rows], dtype=np.float64),
    )


def random_scene(seed: int, n_seq: int = 2, n_frames: int = 15, n_obj: int = 6):
    """A seeded toy run: ``(tracks, labels, seqmap)`` with misses, jitter (IoUs from 0 to 1),
    identity switches, false-positive tracks and per-track scores."""
    rng = np.random.default_rng(seed)
    tracks, labels, seqmap = {}, {}, []
    for s in range(n_seq):
        name = f"{s:04d}"
        gt_rows, trk_rows = [], []
        next_id = 100
        for obj in range(n_obj):
            start, stop = sorted(rng.integers(0, n_frames + 1, size=2))
            size = np.array([1.5, 1.8, 4.2]) * rng.uniform(0.8, 1.2, size=3)
            x0, z0, v, ry = rng.uniform([0, 0, -1, -3], [25, 8, 1, 3])
            tid, switch = next_id, rng.integers(start, stop + 1)
            score = rng.uniform(0.1, 1.0)
            for f in range(start, stop):
                box = np.r_[size, x0 + v * f, 0.0, z0, ry]
                gt_rows.append(dict(frame=f, id=obj, box=box))
                if f == switch:  # an identity switch: the track continues under a new id
                    next_id += 1
                    tid, score = next_id, rng.uniform(0.1, 1.0)
                if rng.random() < 0.85:
                    noise = np.r_[0, 0, 0, rng.normal(0, 0.5), rng.normal(0, 0.1),
                                  rng.normal(0, 0.5), rng.normal(0, 0.1)]
                    trk_rows.append(dict(frame=f, id=tid, box=box + noise, score=score))
            next_id += 1
        for _ in range(3):  # false-positive tracks
            f0 = int(rng.integers(0, n_frames - 3))
            x0, z0, score = rng.uniform(0, 25), rng.uniform(0, 8), rng.uniform(0.1, 0.6)
            for f in range(f0, f0 + 3):
                box = np.r_[1.5, 1.8, 4.2, x0 + 0.2 * f, 0.0, z0, 0.0]
                trk_rows.append(dict(frame=f, id=next_id, box=box, score=score))
            next_id += 1
        tracks[name], labels[name] = make_table(trk_rows), make_table(gt_rows)
        seqmap.append(SeqMapEntry(name, 0, n_frames - 1))
    return tracks, labels, seqmap


def crosscheck(tracks: dict, labels: dict, seqmap: list, *, protocol: str = "strict",
               iou_threshold: float = 0.25) -> tuple[dict, dict, dict]:
    """``(ours, motmetrics' OVERALL row, TrackEval's combined fields)`` of one run, the libraries
    fed the tracks that pass our best threshold (rebuilt here from the files' scores)."""
    from trackenv.metrics import evaluate

    ours = evaluate(tracks, labels, seqmap, protocol=protocol, iou_threshold=iou_threshold)
    runs = {e.name: frames(labels[e.name], score_filter(tracks[e.name], ours["best_threshold"]), e)
            for e in seqmap}
    return (ours, motmetrics_overall(runs, iou_threshold),
            trackeval_combined(runs, iou_threshold))
