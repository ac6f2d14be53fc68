"""The flattened run every evaluation call reads (:func:`trackenv.metrics.clear.prepare_run`
builds it; :mod:`~trackenv.metrics.matching`, :mod:`~trackenv.metrics.clear`,
:mod:`~trackenv.metrics.identity` and :mod:`~trackenv.metrics.recall_sweep` read it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PreparedRun"]


@dataclass(frozen=True)
class PreparedRun:
    """All boxes of a run, flattened; frames are numbered globally (``0..n_frames-1``).

    Ground truth (``G`` boxes, DontCare excluded), sorted by frame: ``gt_frame (G,)``,
    ``gt_ignored (G,)``. Trajectories: ``traj_order (G,)`` sorts the boxes by (trajectory, frame),
    ``traj_of (G,)`` the trajectory index of each sorted box, ``n_gt_traj``.
    Tracker (``T`` boxes), sorted by frame: ``trk_frame (T,)``, ``trk_id (T,)``, ``trk_score (T,)``
    (the track's mean score), ``trk_exempt (T,)`` (neighbouring class or inside DontCare),
    ``trk_small (T,)`` (2D height at most ``min_height``), ``trk_traj (T,)`` (index of the box's
    distinct (sequence, track id)).
    Overlapping pairs (``S``, same frame, IoU > 0), sorted by frame: ``sim_gt (S,)``,
    ``sim_trk (S,)``, ``sim_iou (S,)`` (for the identity and HOTA metrics).
    Candidate pairs (``Q``, IoU at or above the threshold), sorted by frame: ``pair_gt (Q,)``,
    ``pair_trk (Q,)``, ``pair_cost (Q,)`` (``1 - IoU``), ``pair_frame (Q,)``.
    """

    n_frames: int
    gt_frame: np.ndarray
    gt_ignored: np.ndarray
    traj_order: np.ndarray
    traj_of: np.ndarray
    n_gt_traj: int
    trk_frame: np.ndarray
    trk_id: np.ndarray
    trk_score: np.ndarray
    trk_exempt: np.ndarray
    trk_small: np.ndarray
    trk_traj: np.ndarray
    n_trk_traj: int
    sim_gt: np.ndarray
    sim_trk: np.ndarray
    sim_iou: np.ndarray
    pair_gt: np.ndarray
    pair_trk: np.ndarray
    pair_cost: np.ndarray
    pair_frame: np.ndarray
