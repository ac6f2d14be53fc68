"""The AB3DMOT / KITTI 3D MOT evaluation (``docs/evaluation-spec.md``), numpy only.

``evaluate`` / ``evaluate_folders`` return the metrics (fractions, integer counts) under the keys
of the reference ``metrics.json``; ``format_table`` prints them as the papers do (percentages).
Protocols: ``reference`` (the published one) and ``strict`` (no 2D-height rule). Beside the
published fields (:data:`PUBLISHED_KEYS`): IDF1 / IDP / IDR and HOTA / DetA / AssA / LocA
(:data:`EXTRA_KEYS`, ``identity`` and ``hota``), on the boxes of the best single threshold.
``metrics=("nuscenes",)`` (or ``("kitti", "nuscenes")``) adds nuscenes-devkit's tracking metrics
(``nuscenes``: AMOTA, AMOTP, MOTAR, ... per class and their mean) under ``"nuscenes"``.
"""

from trackenv.metrics.clear import CATEGORIES, PROTOCOLS, EvalParams
from trackenv.metrics.iou import iou_3d, iou_3d_matrix
from trackenv.metrics.nuscenes import NUSC_KEYS, evaluate_nuscenes
from trackenv.metrics.nuscenes_boxes import DEVKIT_CLASS_RANGE, NuscParams
from trackenv.metrics.recall_sweep import (
    EXTRA_KEYS,
    METRIC_KEYS,
    METRIC_SETS,
    PUBLISHED_KEYS,
    evaluate,
    evaluate_folders,
    load_track_folder,
    recall_thresholds,
)
from trackenv.metrics.report import (
    JSON_FORMAT,
    eval_json,
    format_nuscenes_table,
    format_table,
    to_json,
    write_json,
)

__all__ = [
    "CATEGORIES",
    "PROTOCOLS",
    "EvalParams",
    "METRIC_KEYS",
    "PUBLISHED_KEYS",
    "EXTRA_KEYS",
    "METRIC_SETS",
    "NUSC_KEYS",
    "NuscParams",
    "DEVKIT_CLASS_RANGE",
    "evaluate",
    "evaluate_nuscenes",
    "evaluate_folders",
    "load_track_folder",
    "recall_thresholds",
    "format_table",
    "format_nuscenes_table",
    "to_json",
    "eval_json",
    "JSON_FORMAT",
    "write_json",
    "iou_3d",
    "iou_3d_matrix",
]
