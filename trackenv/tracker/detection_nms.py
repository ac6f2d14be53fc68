"""Non-maximum suppression of a frame's detections, within and across CAVs, before fusion.

Greedy NMS, as SimpleTrack and ImmortalTracker run on their detections before tracking: per
environment, the valid detections in decreasing score; each one that is still in is kept and
suppresses every later one whose overlap with it (``iou_bev`` or ``iou_3d``,
:mod:`trackenv.geometry`) is at least the threshold. ``scope`` says which pairs may suppress:
``within`` one CAV (the detector's own duplicates), ``across`` CAVs (two CAVs' boxes of one
object, a known source of false tracks when their pose error makes the second box miss the
association), or ``both``.

Which box survives: the one with the highest score; on a tie the receiver's (the lower CAV
index), then the earlier detection. What the tracker does with a suppressed detection
(``TrackerConfig.detection_nms_suppressed``): ``drop`` removes it from the frame (SimpleTrack,
ImmortalTracker: its score and box are not used); ``update`` keeps it for association, so it
still updates the track it matches (the multi-sensor fusion keeps the second CAV's
measurement), but it never starts a track. Inference only (an index selection, no
gradients): computed on numpy arrays on both the numpy and the torch path of the step.
"""

from __future__ import annotations

import numba
import numpy as np

from trackenv import geometry

__all__ = ["NMS_SCOPES", "NMS_METRICS", "NMS_SUPPRESSED", "suppressed", "apply", "check_options"]

NMS_SCOPES = ("within", "across", "both")
NMS_METRICS = ("iou_bev", "iou_3d")
NMS_SUPPRESSED = ("drop", "update")
_SCOPE_CODE = {"within": 0, "across": 1, "both": 2}


def check_options(threshold: float, scope: str, metric: str, suppressed_: str) -> None:
    """ValueError naming the ``TrackerConfig.detection_nms*`` field and its bad value."""
    if not (0.0 <= threshold <= 1.0):  # also refuses NaN
        raise ValueError(f"TrackerConfig.detection_nms must lie in [0, 1] (0: off) ({threshold})")
    for name, value, allowed in (("scope", scope, NMS_SCOPES), ("metric", metric, NMS_METRICS),
                                 ("suppressed", suppressed_, NMS_SUPPRESSED)):
        if value not in allowed:
            raise ValueError(f"TrackerConfig.detection_nms_{name} must be one of {allowed}"
                             f" ({value!r})")


@numba.njit(cache=True, nogil=True)
def _greedy_kernel(start, count, cav, overlap, threshold, scope, out):
    """Per environment ``e``: candidates ``start[e] .. start[e] + count[e] - 1`` (ranked),
    ``overlap`` their ``count x count`` matrix (row-major, environment after environment);
    ``out`` (candidates,) True where suppressed."""
    at = 0
    for e in range(start.shape[0]):
        s, n = start[e], count[e]
        for i in range(n):
            if out[s + i]:
                continue
            for j in range(i + 1, n):
                same = cav[s + i] == cav[s + j]
                if (scope == 0 and not same) or (scope == 1 and same):
                    continue
                if overlap[at + i * n + j] >= threshold:
                    out[s + j] = True
        at += n * n


def suppressed(boxes: np.ndarray, score: np.ndarray, mask: np.ndarray, *, threshold: float,
               scope: str = "both", metric: str = "iou_bev") -> np.ndarray:
    """``(B, C, D)`` bool: the valid detections (``mask (B, C, D)``) that greedy NMS removes,
    given boxes ``(B, C, D, 7)`` (internal order) and scores ``(B, C, D)`` (numpy): ranked by
    decreasing score (ties: lower CAV, then lower detection index), a detection is suppressed
    when a kept, higher-ranked one in ``scope`` overlaps it by ``metric >= threshold``."""
    n_env, n_cav, n_det = mask.shape
    env, flat = np.nonzero(mask.reshape(n_env, n_cav * n_det))  # CAV-major within each env
    rank = np.lexsort((flat, -score.reshape(n_env, -1)[env, flat].astype(np.float64), env))
    env, flat = env[rank], flat[rank]
    count = np.bincount(env, minlength=n_env).astype(np.int64)
    start = np.cumsum(count) - count
    # every ordered pair (i, j) of one environment's candidates, row-major per environment
    local = [np.indices((n, n)).reshape(2, -1) + s for s, n in zip(start, count, strict=True)]
    ia, ib = (np.concatenate([p[k] for p in local]) if local else np.zeros(0, np.int64)
              for k in (0, 1))
    cand_boxes = np.ascontiguousarray(boxes.reshape(n_env, n_cav * n_det, 7)[env, flat],
                                      dtype=np.float64)
    overlap = geometry.gathered(metric, cand_boxes, cand_boxes, ia, ib) if len(ia) else \
        np.zeros(0)
    out = np.zeros(len(env), dtype=bool)
    _greedy_kernel(start, count, flat // n_det, np.ascontiguousarray(overlap, np.float64),
                   float(threshold), _SCOPE_CODE[scope], out)
    result = np.zeros((n_env, n_cav * n_det), dtype=bool)
    result[env[out], flat[out]] = True
    return result.reshape(n_env, n_cav, n_det)


def apply(boxes: np.ndarray, score: np.ndarray, mask: np.ndarray, config) -> tuple:
    """``(mask, may_birth)`` of a frame after the NMS of ``config`` (a
    :class:`~trackenv.tracker.TrackerConfig` with ``detection_nms > 0``): ``drop``: the mask
    without the suppressed detections, ``may_birth`` None; ``update``: the mask as it is and
    ``may_birth (B, C, D)`` False at the suppressed ones."""
    gone = suppressed(boxes, score, mask, threshold=config.detection_nms,
                      scope=config.detection_nms_scope, metric=config.detection_nms_metric)
    if config.detection_nms_suppressed == "drop":
        return mask & ~gone, None
    return mask, ~gone
