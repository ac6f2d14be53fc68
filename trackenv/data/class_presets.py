"""AB3DMOT's dataset conventions and per-class tracker settings, as named presets.

A dataset convention (``trackenv track --dataset kitti|nuscenes``) fixes what AB3DMOT fixes per
dataset:

- the class table: the detection files' type ids and the names the results are written with
  (:data:`trackenv.data.v2v4real.TYPE_NAMES`, AB3DMOT's ``det_id2str`` in
  ``AB3DMOT_libs/utils.py``; KITTI 1 Pedestrian, 2 Car, 3 Cyclist; nuScenes 1 Pedestrian,
  2 Car, 3 Bicycle, 4 Motorcycle, 5 Bus, 6 Trailer, 7 Truck). Another type id is refused;
- the classes (``car``, ... : the lower-cased names) in the order AB3DMOT tracks them, its
  ``cat_list`` (``configs/KITTI.yml``: Car, Pedestrian, Cyclist; ``configs/nuScenes.yml``:
  Car, Pedestrian, Bicycle, Motorcycle, Bus, Trailer, Truck); ``--category all`` is that list;
- each detector's per-class association and life-cycle settings (:data:`SETTINGS`, AB3DMOT's
  ``get_param`` in ``AB3DMOT_libs/model.py``), on top of the ``ab3dmot`` preset of
  :class:`~trackenv.tracker.TrackerConfig` (float64 filter, ``P0 = diag(10 x7, 10000 x3)``,
  ``Q = diag(1 x7, 0.01 x3)``, ``R = I7``, the same Kalman filter for both datasets):

| dataset / detector | class | matching | affinity >= / distance <= | min_hits | max_age |
|---|---|---|---|---|---|
| kitti / pointrcnn, pvrcnn | car | Hungarian | GIoU 3D -0.2 | 3 | 2 |
| | pedestrian | greedy | GIoU 3D -0.4 | 1 | 4 |
| | cyclist | Hungarian | 3D centre distance 2 m | 3 | 4 |
| nuscenes / centerpoint | car | greedy | GIoU 3D -0.4 | 1 | 2 |
| | pedestrian | greedy | GIoU 3D -0.5 | 1 | 2 |
| | bicycle | greedy | 3D centre distance 6 m | 3 | 2 |
| | motorcycle | greedy | GIoU 3D -0.7 | 3 | 2 |
| | bus | greedy | GIoU 3D -0.4 | 1 | 2 |
| | trailer | greedy | GIoU 3D -0.3 | 3 | 2 |
| | truck | greedy | GIoU 3D -0.4 | 1 | 2 |
| nuscenes / megvii | car | greedy | GIoU 3D -0.5 | 1 | 2 |
| | pedestrian | greedy | 3D centre distance 2 m | 1 | 2 |
| | bicycle | greedy | GIoU 3D -0.6 | 3 | 2 |
| | motorcycle | greedy | GIoU 3D -0.8 | 3 | 2 |
| | bus | greedy | GIoU 3D -0.2 | 1 | 2 |
| | trailer | greedy | GIoU 3D -0.2 | 3 | 2 |
| | truck | greedy | GIoU 3D -0.2 | 1 | 2 |

(3D centre distance: :func:`trackenv.geometry.center_distance_3d`, between the boxes' geometric
centres ``(x, y - h/2, z)``, as AB3DMOT's ``dist_3d`` between the means of the 8 corners.)

Motion model: every class keeps AB3DMOT's constant velocity (``motion_model: cv``), so every
preset reproduces AB3DMOT's numbers; another model per class
(:mod:`trackenv.tracker.motion_models`: ``ca``, ``ctrv``, ``ctra``, ``bicycle``) is a
``classes:`` entry of a ``trackenv track --config`` file (``classes: {car: {motion_model:
ctra}}``, on top of these settings; ``docs/motion-models.md``).

Ids: AB3DMOT (``main.py``) keeps one id counter for the whole run, from 1, across sequences
**and across classes**: the classes are tracked one after the other in ``cat_list`` order, and
each sequence's tracker starts at the id after the last one created before (created, not
output: a track that never reached ``min_hits`` used its id too), for KITTI and nuScenes alike.
``trackenv track --category ...`` does the same, in the order given (``all``: ``cat_list``'s).
"""

from __future__ import annotations

from collections.abc import Sequence

from trackenv import association
from trackenv.data.v2v4real import TYPE_NAMES
from trackenv.tracker import TrackerConfig

__all__ = ["DATASETS", "CLASS_ORDER", "DETECTORS", "SETTINGS", "PRESET_FIELDS", "CATEGORIES",
           "DETECTION_TYPE", "class_type", "class_name", "check_categories", "check_detector",
           "category_config", "describe_settings"]

DATASETS = tuple(TYPE_NAMES)  # ("kitti", "nuscenes")
CLASS_ORDER = {  # AB3DMOT's cat_list (configs/KITTI.yml, configs/nuScenes.yml): the id order
    "kitti": ("car", "pedestrian", "cyclist"),
    "nuscenes": ("car", "pedestrian", "bicycle", "motorcycle", "bus", "trailer", "truck"),
}
PRESET_FIELDS = ("algorithm", "metric", "threshold", "min_hits", "max_age")
_G, _H = "greedy", "hungarian"
_KITTI = {"car": (_H, "giou_3d", -0.2, 3, 2), "pedestrian": (_G, "giou_3d", -0.4, 1, 4),
          "cyclist": (_H, "dist_3d", 2.0, 3, 4)}
# (algorithm, metric, threshold, min_hits, max_age) of AB3DMOT_libs/model.py get_param
SETTINGS = {
    ("kitti", "pointrcnn"): _KITTI,
    ("kitti", "pvrcnn"): _KITTI,  # get_param tunes PV-RCNN to the same values
    ("nuscenes", "centerpoint"): {
        "car": (_G, "giou_3d", -0.4, 1, 2), "pedestrian": (_G, "giou_3d", -0.5, 1, 2),
        "bicycle": (_G, "dist_3d", 6.0, 3, 2), "motorcycle": (_G, "giou_3d", -0.7, 3, 2),
        "bus": (_G, "giou_3d", -0.4, 1, 2), "trailer": (_G, "giou_3d", -0.3, 3, 2),
        "truck": (_G, "giou_3d", -0.4, 1, 2)},
    ("nuscenes", "megvii"): {
        "car": (_G, "giou_3d", -0.5, 1, 2), "pedestrian": (_G, "dist_3d", 2.0, 1, 2),
        "bicycle": (_G, "giou_3d", -0.6, 3, 2), "motorcycle": (_G, "giou_3d", -0.8, 3, 2),
        "bus": (_G, "giou_3d", -0.2, 1, 2), "trailer": (_G, "giou_3d", -0.2, 3, 2),
        "truck": (_G, "giou_3d", -0.2, 1, 2)},
}
DETECTORS = {d: tuple(det for ds, det in SETTINGS if ds == d) for d in DATASETS}
CATEGORIES = CLASS_ORDER["kitti"]
DETECTION_TYPE = {c: t for t, c in ((t, n.lower()) for t, n in TYPE_NAMES["kitti"].items())}


def _check_dataset(dataset: str) -> str:
    if dataset not in DATASETS:
        raise ValueError(f"dataset must be one of {DATASETS} ({dataset!r})")
    return dataset


def class_type(category: str, dataset: str = "kitti") -> int:
    """The detection files' type id of ``category`` under ``dataset``'s class table."""
    table = TYPE_NAMES[_check_dataset(dataset)]
    return next(t for t, name in table.items() if name.lower() == category)


def class_name(category: str, dataset: str = "kitti") -> str:
    """The name ``category`` is written with (and AB3DMOT's folder name: ``Car``, ...)."""
    return TYPE_NAMES[_check_dataset(dataset)][class_type(category, dataset)]


def check_categories(categories: Sequence[str], dataset: str = "kitti") -> tuple[str, ...]:
    """``categories`` lower-cased, validated, without repeats; ``["all"]``: every class of
    ``dataset`` in AB3DMOT's order."""
    order = CLASS_ORDER[_check_dataset(dataset)]
    out = tuple(str(c).lower() for c in categories)
    if out == ("all",):
        return order
    bad = [c for c in out if c not in order]
    if bad:
        raise ValueError(f"category must be one of {order} or all for dataset {dataset}"
                         f" ({bad[0]!r})")
    if len(set(out)) != len(out):
        raise ValueError(f"categories repeat ({list(categories)})")
    return out


def check_detector(detector: str | None, dataset: str = "kitti") -> str:
    """``detector`` validated for ``dataset`` (None: KITTI's ``pointrcnn``; nuScenes has no
    default, its two tables differ)."""
    options = DETECTORS[_check_dataset(dataset)]
    if detector is None and dataset == "kitti":
        return "pointrcnn"
    if detector not in options:
        raise ValueError(f"detector must be one of {options} for dataset {dataset}"
                         f" ({detector!r}; AB3DMOT's per-class settings differ by detector)")
    return detector


def category_config(category: str, base: TrackerConfig | None = None, *,
                    dataset: str = "kitti", detector: str | None = None) -> TrackerConfig:
    """``base`` (default: the ``ab3dmot`` preset) with ``category``'s AB3DMOT settings for
    ``dataset`` and ``detector`` (:func:`check_detector`)."""
    (category,) = check_categories([category], dataset)
    values = SETTINGS[(dataset, check_detector(detector, dataset))][category]
    base = TrackerConfig.preset("ab3dmot") if base is None else base
    return base.replace(**dict(zip(PRESET_FIELDS, values, strict=True)))


def describe_settings(config: TrackerConfig) -> str:
    """``greedy, giou_3d >= -0.4, min_hits 1, max_age 2`` (distances: ``dist_3d <= 6 m``; a
    motion model other than ``cv`` added: ``, motion ctra``)."""
    unit = " m" if config.metric.startswith("dist") else ""
    bound = (f"<= {config.threshold:g}{unit}" if config.metric in association.DISTANCE_METRICS
             else f">= {config.threshold:g}")
    motion = "" if config.motion_model == "cv" else f", motion {config.motion_model}"
    return (f"{config.algorithm}, {config.metric} {bound}, min_hits {config.min_hits},"
            f" max_age {config.max_age}{motion}")
