"""``trackenv track``'s dataset conventions and per-class runs: the ``--dataset``,
``--category`` and ``--detector`` options and the one rule between ``--config`` and
``--category``.

``--dataset kitti|nuscenes`` is the class table (the type ids accepted and the names written:
:data:`trackenv.data.v2v4real.TYPE_NAMES`) and the classes ``--category`` takes;
``--category CLASS ...`` (or ``all``: AB3DMOT's order) tracks each class with AB3DMOT's
settings for ``--detector`` (:mod:`trackenv.data.class_presets`), ids continuing across the
classes. Those settings are the tracker's ``algorithm``, ``metric``, ``threshold``,
``min_hits`` and ``max_age``; a ``--config`` whose ``overrides`` set one of them is refused with
``--category`` (the rule: the per-class settings never replace a config's silently; the
config's other fields apply under ``--category``).
"""

from __future__ import annotations

import argparse

from trackenv.data.class_presets import (
    DATASETS,
    PRESET_FIELDS,
    category_config,
    check_categories,
    check_detector,
    class_name,
)
from trackenv.tracker import TrackerConfig

__all__ = ["add_class_arguments", "category_folders", "class_configs"]


def add_class_arguments(parser: argparse.ArgumentParser) -> None:
    """``--dataset``, ``--category``, ``--detector``."""
    parser.add_argument("--dataset", choices=DATASETS, default="kitti",
                        help="class table: type ids accepted and names written (kitti: 1"
                             " Pedestrian, 2 Car, 3 Cyclist; nuscenes: 1 Pedestrian, 2 Car,"
                             " 3 Bicycle, 4 Motorcycle, 5 Bus, 6 Trailer, 7 Truck) and the"
                             " classes of --category")
    parser.add_argument("--category", nargs="+", metavar="CLASS", default=None,
                        help="classes of --dataset (kitti: car pedestrian cyclist; nuscenes: car"
                             " pedestrian bicycle motorcycle bus trailer truck) or all (that"
                             " order): AB3DMOT's per-class settings for --detector, detections"
                             " of that type only, ids continuing across classes; several go to"
                             " OUT/<class>/. The settings replace algorithm, metric, threshold,"
                             " min_hits, max_age: a --config setting one of these is refused")
    parser.add_argument("--detector", default=None, metavar="NAME",
                        help="the per-class settings of --category: kitti pointrcnn (default)"
                             " or pvrcnn; nuscenes centerpoint or megvii (required)")


def category_folders(folders, category: str | None, dataset: str = "kitti") -> list[str]:
    """``folders`` with ``{category}`` replaced by AB3DMOT's class name (``Car``, ...)."""
    if category is None:
        return list(folders)
    return [str(f).replace("{category}", class_name(category, dataset)) for f in folders]


def class_configs(args: argparse.Namespace, config: TrackerConfig, overrides, classes=None
                  ) -> list[tuple[str | None, TrackerConfig]]:
    """``(category, tracker config)`` of each run: ``[(None, config)]`` without ``--category``,
    else each class of ``--dataset`` with AB3DMOT's settings for ``--detector`` on top of
    ``config`` (:func:`trackenv.data.class_presets.category_config`), then the ``--config``'s
    ``classes`` overrides of that class (e.g. its motion model). The one precedence rule:
    those settings replace :data:`~trackenv.data.class_presets.PRESET_FIELDS`, so a ``--config``
    whose ``overrides`` set one of them is refused (never silently replaced); a class's own
    ``classes`` entry may set them."""
    classes = classes or {}
    if args.category is None:
        if args.detector is not None:
            raise ValueError("--detector selects the per-class settings of --category")
        if classes:
            raise ValueError(f"{args.config}: classes: per-class overrides need --category")
        return [(None, config)]
    categories = check_categories(args.category, args.dataset)
    detector = check_detector(args.detector, args.dataset)
    clash = [f for f in PRESET_FIELDS if f in (overrides or {})]
    if clash:
        raise ValueError(f"{args.config}: overrides set {', '.join(clash)}, which --category"
                         f" replaces by AB3DMOT's {args.dataset} {detector} setting of each"
                         " class: drop them from the config or drop --category (the config's"
                         " other fields apply under --category)")
    unknown = sorted(set(classes) - set(check_categories(["all"], args.dataset)))
    if unknown:
        raise ValueError(f"{args.config}: classes: {unknown[0]!r} is not a class of dataset"
                         f" {args.dataset}")
    return [(c, category_config(c, config, dataset=args.dataset, detector=detector).replace(
        **classes.get(c, {}))) for c in categories]

