"""``trackenv track --save-covariance``: each written box's position covariance beside its file.

``NNNN.npz`` next to ``NNNN.txt``, row for row with the result file: ``frame (N,)``,
``track_id (N,)`` and ``P_xz (N, 2, 2)``, the ground-plane ``(x, z)`` block of the track's
covariance when the box was written (posterior if updated in that frame, prior if coasting);
``trackenv plot`` draws it as 2-sigma ellipses. The sequences are run once more, as one batch,
through the public :func:`trackenv.tracker.step` (which returns ``P``), and every box of that
run must equal the written one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from trackenv import geometry, tracker
from trackenv.data.v2v4real import TrackTable, load_detection_folders
from trackenv.sequence import pad_detections

__all__ = ["XZ", "covariance_tables", "write_covariances"]

XZ = [0, 2]  # the ground plane (x, z) in the state (x, y, z, ry, l, w, h, vx, vy, vz)


def _emitted(out, state, t: int, num_frames: np.ndarray) -> list[tuple]:
    """Per environment: ``(box (n, 7), P_xz (n, 2, 2))`` of the boxes written at frame ``t``, in
    the files' order (decreasing creation order)."""
    emit = out["emit"].numpy() & (t < num_frames)[:, None]
    order, box = out["order"].numpy(), out["box"].numpy()
    cov = state["P"].numpy()[:, :, XZ][:, :, :, XZ]
    rows = []
    for b in range(emit.shape[0]):
        slot = np.flatnonzero(emit[b])
        slot = slot[np.argsort(-order[b, slot], kind="stable")]
        rows.append((box[b, slot], cov[b, slot]))
    return rows


def covariance_tables(folders, seqmap, config: tracker.TrackerConfig,
                      tables: dict[str, TrackTable]) -> dict[str, dict[str, np.ndarray]]:
    """``{sequence: {"frame", "track_id", "P_xz"}}`` for the result ``tables`` of ``folders``
    tracked with ``config`` (constant covariance: the preset's ``R`` and ``P0``)."""
    loaded = load_detection_folders(list(folders), list(seqmap))
    batch = pad_detections([(e, loaded[e.name]) for e in seqmap])
    state = tracker.init_state(len(seqmap), config)
    per_env: list[list] = [[] for _ in seqmap]
    with torch.no_grad():
        for t in range(batch.boxes.shape[0]):
            state, out = tracker.step(state, batch.boxes[t], batch.score[t], batch.mask[t],
                                      config)
            for b, (box, cov) in enumerate(_emitted(out, state, t, batch.num_frames)):
                per_env[b].append((box, cov))
    result = {}
    for entry, rows in zip(seqmap, per_env, strict=True):
        table = tables[entry.name]
        box = np.concatenate([r[0] for r in rows]).reshape(-1, 7)
        cov = np.concatenate([r[1] for r in rows]).reshape(-1, 2, 2)
        same = box.shape[0] == len(table) and np.allclose(
            geometry.internal_to_file(box.astype(np.float64)), table.box3d, rtol=0, atol=1e-9)
        if not same:
            raise ValueError(f"sequence {entry.name}: the covariance run does not reproduce the"
                             f" result file ({box.shape[0]} vs {len(table)} boxes)")
        result[entry.name] = {"frame": table.frame, "track_id": table.track_id,
                              "P_xz": cov.astype(np.float64)}
    return result


def write_covariances(out, folders, seqmap, config: tracker.TrackerConfig,
                      tables: dict[str, TrackTable]) -> None:
    """Write ``out/NNNN.npz`` (:func:`covariance_tables`) for every sequence of ``seqmap``."""
    for name, arrays in covariance_tables(folders, seqmap, config, tables).items():
        np.savez(Path(out) / f"{name}.npz", **arrays)
