"""``trackenv track --save-covariance``: each written box's position covariance beside its file.

``NNNN.npz`` next to ``NNNN.txt``, row for row with the result file: ``frame (N,)``,
``track_id (N,)`` and ``P_xz (N, 2, 2)``, the ground-plane ``(x, z)`` block of the track's
covariance when the box was written (posterior if updated in that frame, prior if coasting);
``trackenv plot`` draws it as 2-sigma ellipses. The sequences are run once more, as one batch,
through the sequence runner (:func:`trackenv.envs.rollout.run_batch` collecting
:func:`trackenv.envs.rollout.covariance_rows`), and every box of that run must equal the written
one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trackenv import tracker
from trackenv.data.v2v4real import TrackTable, load_detection_folders
from trackenv.envs.rollout import covariance_rows, run_batch
from trackenv.envs.track_data import pad_detections

__all__ = ["covariance_tables", "write_covariances"]


def covariance_tables(folders, seqmap, config: tracker.TrackerConfig,
                      tables: dict[str, TrackTable]) -> dict[str, dict[str, np.ndarray]]:
    """``{sequence: {"frame", "track_id", "P_xz"}}`` for the result ``tables`` of ``folders``
    tracked with ``config`` (constant covariance: the preset's ``R`` and ``P0``), from one more
    run of the sequence runner that collects each written box's covariance."""
    loaded = load_detection_folders(list(folders), list(seqmap))
    data = pad_detections([(e, loaded[e.name]) for e in seqmap])
    again, _, cov = run_batch(data, config, collect=covariance_rows)
    result = {}
    for entry, table, run, p_xz in zip(seqmap, map(tables.get, data.names), again, cov,
                                       strict=True):
        same = len(run) == len(table) and np.allclose(run.box3d, table.box3d, rtol=0, atol=1e-9)
        if not same:
            raise ValueError(f"sequence {entry.name}: the covariance run does not reproduce the"
                             f" result file ({len(run)} vs {len(table)} boxes)")
        result[entry.name] = {"frame": table.frame, "track_id": table.track_id,
                              "P_xz": p_xz.reshape(-1, 2, 2).astype(np.float64)}
    return result


def write_covariances(out, folders, seqmap, config: tracker.TrackerConfig,
                      tables: dict[str, TrackTable]) -> None:
    """Write ``out/NNNN.npz`` (:func:`covariance_tables`) for every sequence of ``seqmap``."""
    for name, arrays in covariance_tables(folders, seqmap, config, tables).items():
        np.savez(Path(out) / f"{name}.npz", **arrays)
