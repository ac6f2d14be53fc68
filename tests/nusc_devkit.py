"""Feeding nuscenes-devkit 1.2.0's tracking evaluation the boxes of trackenv's KITTI-format tables
(used by ``test_metrics_nuscenes_devkit.py``; the runs fed come from ``nusc_scenes.py``).

The mapping of our files to the devkit's boxes (written here only):
- a sequence of the map is a scene (named after a scene of the devkit's ``val`` split, so that
  ``create_tracks(..., "val")`` keeps it), each frame ``first..last`` a sample chained by
  ``next``, with ``timestamp`` = the frame number;
- a line of type ``T`` (not DontCare) is a ``TrackingBox`` of ``tracking_name = T.lower()``,
  ``tracking_id = "sequence/T.lower()/id"`` (a track is a (sequence, class, id); nuScenes'
  instance tokens are unique over the whole dataset), ``translation =
  (x, z, -y)`` (the file's ground plane ``(x, z)`` is the devkit's ``(x, y)``), ``size =
  (w, l, h)``, ``rotation`` the yaw quaternion, ``tracking_score`` the line's score (-1 for
  ground truth), ``num_pts`` -1 (never filtered);
- the ego pose of every sample is the origin (so ``ego_dist = |(x, z)|``) and no sample has
  bicycle-rack annotations.
Then the devkit's own ``add_center_dist``, ``filter_eval_boxes`` (the class ranges given, else
infinite ones), ``create_tracks`` (track-mean scores, interpolation) and
``TrackingEval.evaluate`` (an instance built without its dataset-loading ``__init__``).
"""

from __future__ import annotations

import math

import pytest

from trackenv.data.v2v4real import SeqMapEntry, TrackTable

pytest.importorskip("nuscenes.eval.tracking.algo", reason="nuscenes-devkit not importable",
                    exc_type=ImportError)

from nuscenes.eval.common.config import config_factory  # noqa: E402
from nuscenes.eval.common.data_classes import EvalBoxes  # noqa: E402
from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes  # noqa: E402
from nuscenes.eval.tracking.data_classes import TrackingBox, TrackingConfig  # noqa: E402
from nuscenes.eval.tracking.evaluate import TrackingEval  # noqa: E402
from nuscenes.eval.tracking.loaders import create_tracks  # noqa: E402
from nuscenes.utils.splits import create_splits_scenes  # noqa: E402
from pyquaternion import Quaternion  # noqa: E402

# the devkit's metric names -> ours
KEYS = {"amota": "AMOTA", "amotp": "AMOTP", "motar": "MOTAR", "mota": "MOTA", "motp": "MOTP",
        "recall": "Recall", "gt": "GT", "tp": "TP", "fp": "FP", "fn": "FN", "ids": "IDS",
        "frag": "FRAG", "mt": "MT", "ml": "ML", "faf": "FAF", "tid": "TID", "lgd": "LGD"}


class FakeNuScenes:
    """The tables of a ``NuScenes`` object that the devkit's tracking loaders read."""

    def __init__(self, seqmap: list[SeqMapEntry]):
        val = create_splits_scenes()["val"]
        self.tables = {"sample": {}, "scene": {}, "sample_annotation": {},
                       "sample_data": {"lidar": {"ego_pose_token": "origin"}},
                       "ego_pose": {"origin": {"translation": [0.0, 0.0, 0.0]}}}
        for entry, scene_name in zip(seqmap, val, strict=False):
            tokens = [sample_token(entry, f) for f in range(entry.first, entry.last + 1)]
            self.tables["scene"][entry.name] = {
                "name": scene_name, "first_sample_token": tokens[0],
                "last_sample_token": tokens[-1]}
            for f, token, nxt in zip(range(entry.first, entry.last + 1), tokens,
                                     tokens[1:] + [""], strict=True):
                self.tables["sample"][token] = {
                    "scene_token": entry.name, "timestamp": f, "next": nxt,
                    "data": {"LIDAR_TOP": "lidar"}, "anns": []}

    def get(self, table: str, token: str) -> dict:
        return self.tables[table][token]


def sample_token(entry: SeqMapEntry, frame: int) -> str:
    return f"{entry.name}/{frame}"


def to_eval_boxes(tables: dict[str, TrackTable], seqmap: list[SeqMapEntry],
                  gt: bool) -> EvalBoxes:
    """Every sample of the map (empty ones too) with its boxes in file order."""
    per_sample = {sample_token(e, f): [] for e in seqmap for f in range(e.first, e.last + 1)}
    for entry in seqmap:
        t = tables[entry.name]
        for i in range(len(t)):
            name = str(t.type[i]).lower()
            if name == "dontcare":
                continue
            h, w, length, x, y, z, ry = (float(v) for v in t.box3d[i])
            per_sample[sample_token(entry, int(t.frame[i]))].append(TrackingBox(
                sample_token=sample_token(entry, int(t.frame[i])),
                translation=(x, z, -y), size=(w, length, h),
                rotation=tuple(Quaternion(axis=(0.0, 0.0, 1.0), angle=-ry).elements),
                tracking_id=f"{entry.name}/{name}/{int(t.track_id[i])}", tracking_name=name,
                tracking_score=-1.0 if gt else float(t.score[i])))
    boxes = EvalBoxes()
    for token, sample_boxes in per_sample.items():
        boxes.add_boxes(token, sample_boxes)
    return boxes


def devkit_evaluate(tracks: dict[str, TrackTable], labels: dict[str, TrackTable],
                    seqmap: list[SeqMapEntry], classes: list[str],
                    class_range: dict[str, float] | None = None):
    """``(per-class fields, mean fields, metric data list)`` of the devkit, our key names."""
    worst = config_factory("tracking_nips_2019").metric_worst
    ranges = class_range or dict.fromkeys(classes, math.inf)
    cfg = TrackingConfig(
        tracking_names=list(classes), pretty_tracking_names={c: c for c in classes},
        tracking_colors=dict.fromkeys(classes, "C0"), class_range=ranges,
        dist_fcn="center_distance", dist_th_tp=2.0, min_recall=0.1, max_boxes_per_sample=500,
        metric_worst=worst, num_thresholds=40)
    nusc = FakeNuScenes(seqmap)
    gt_boxes = to_eval_boxes(labels, seqmap, gt=True)
    pred_boxes = to_eval_boxes(tracks, seqmap, gt=False)
    gt_boxes = filter_eval_boxes(nusc, add_center_dist(nusc, gt_boxes), cfg.class_range)
    pred_boxes = filter_eval_boxes(nusc, add_center_dist(nusc, pred_boxes), cfg.class_range)
    ev = TrackingEval.__new__(TrackingEval)
    ev.cfg, ev.verbose, ev.output_dir, ev.render_classes = cfg, False, None, None
    ev.tracks_gt = create_tracks(gt_boxes, nusc, "val", gt=True)
    ev.tracks_pred = create_tracks(pred_boxes, nusc, "val", gt=False)
    metrics, md_list = ev.evaluate()
    per_class = {c: {KEYS[m]: metrics.label_metrics[m][c] for m in KEYS} for c in classes}
    mean = {KEYS[m]: metrics.compute_metric(m, "all") for m in KEYS}
    return per_class, mean, md_list
