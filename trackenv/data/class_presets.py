"""AB3DMOT's per-class KITTI settings as named presets, and runs over several classes.

AB3DMOT tracks each KITTI class on its own (``main.py``: one run per category, PointRCNN
detections), with these association and life-cycle settings (its ``get_param`` for KITTI);
everything else is the ``ab3dmot`` preset of :class:`~trackenv.tracker.TrackerConfig`
(float64 filter, ``P0 = diag(10 x7, 10000 x3)``, ``Q = diag(1 x7, 0.01 x3)``, ``R = I7``):

| category | matching | affinity, threshold | min_hits | max_age | detection type |
|---|---|---|---|---|---|
| ``car`` | Hungarian | GIoU 3D >= -0.2 | 3 | 2 | 2 |
| ``pedestrian`` | greedy | GIoU 3D >= -0.4 | 1 | 4 | 1 |
| ``cyclist`` | Hungarian | 3D centre distance <= 2 m | 3 | 4 | 3 |

(3D centre distance: :func:`trackenv.geometry.center_distance_3d`, between the boxes' geometric
centres ``(x, y - h/2, z)``, as AB3DMOT's ``dist3d`` between the means of the 8 corners.)

Ids: AB3DMOT keeps one id counter for the whole run, across sequences **and across
categories**: the categories are tracked one after the other and each starts its first
sequence's first track at the id after the last one the previous category created (created,
not output: a track that never reached ``min_hits`` used its id too), so one class's ids never
collide with another's. ``trackenv track --category car pedestrian cyclist`` does the same.
"""

from __future__ import annotations

from collections.abc import Sequence

from trackenv.tracker import TrackerConfig

__all__ = ["CATEGORIES", "KITTI_SETTINGS", "DETECTION_TYPE", "KITTI_NAME", "category_config",
           "check_categories"]

CATEGORIES = ("car", "pedestrian", "cyclist")
KITTI_SETTINGS = {
    "car": {"algorithm": "hungarian", "metric": "giou_3d", "threshold": -0.2,
            "min_hits": 3, "max_age": 2},
    "pedestrian": {"algorithm": "greedy", "metric": "giou_3d", "threshold": -0.4,
                   "min_hits": 1, "max_age": 4},
    "cyclist": {"algorithm": "hungarian", "metric": "dist_3d", "threshold": 2.0,
                "min_hits": 3, "max_age": 4},
}
DETECTION_TYPE = {"car": 2, "pedestrian": 1, "cyclist": 3}  # AB3DMOT detection files' type
KITTI_NAME = {"car": "Car", "pedestrian": "Pedestrian", "cyclist": "Cyclist"}


def check_categories(categories: Sequence[str]) -> tuple[str, ...]:
    """``categories`` lower-cased, validated, without repeats."""
    out = tuple(str(c).lower() for c in categories)
    bad = [c for c in out if c not in CATEGORIES]
    if bad:
        raise ValueError(f"category must be one of {CATEGORIES} ({bad[0]!r})")
    if len(set(out)) != len(out):
        raise ValueError(f"categories repeat ({list(categories)})")
    return out


def category_config(category: str, base: TrackerConfig | None = None) -> TrackerConfig:
    """``base`` (default: the ``ab3dmot`` preset) with ``category``'s AB3DMOT KITTI settings."""
    (category,) = check_categories([category])
    base = TrackerConfig.preset("ab3dmot") if base is None else base
    return base.replace(**KITTI_SETTINGS[category])

