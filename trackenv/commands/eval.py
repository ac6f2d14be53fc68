"""``trackenv eval``: evaluate a folder of tracking results against a folder of labels."""

from __future__ import annotations

import argparse
import errno
import json
import sys
from pathlib import Path

from trackenv.metrics import (
    CATEGORIES,
    PROTOCOLS,
    evaluate_folders,
    format_table,
    to_json,
    write_json,
)

HELP = "evaluate tracking results (AMOTA, AMOTP, sAMOTA, MOTA, MT, ML, IDS, FRAG, ...)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tracks", required=True, help="folder of result files NNNN.txt")
    parser.add_argument("--labels", required=True, help="folder of label files NNNN.txt")
    parser.add_argument("--seqmap", default=None,
                        help="sequence map (default: seqmap.txt in the labels folder)")
    parser.add_argument("--protocol", choices=sorted(PROTOCOLS), default="reference",
                        help="reference: the published protocol; strict: no 2D-height rule")
    parser.add_argument("--category", choices=sorted(CATEGORIES), default="car")
    parser.add_argument("--iou-threshold", type=float, default=0.25,
                        help="3D IoU needed for a match (default 0.25)")
    parser.add_argument("--json", default=None,
                        help="also write the metrics here (fractions, integer counts); '-':"
                             " to stdout (the table then goes to stderr)")


def check_json_target(path) -> None:
    """Raise the ``OSError`` that writing ``--json path`` would raise, before the evaluation."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder, --json needs a file", str(path))
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, "is not a folder", str(parent))


def run(args: argparse.Namespace) -> int:
    to_stdout = args.json == "-"
    if args.json is not None and not to_stdout:
        check_json_target(args.json)
    result = evaluate_folders(
        args.tracks, args.labels, seqmap=args.seqmap, protocol=args.protocol,
        iou_threshold=args.iou_threshold, category=args.category,
        warn=lambda line: print(f"trackenv eval: warning: {line}", file=sys.stderr),
    )
    # with --json - the JSON alone goes to stdout (for pipes) and the table to stderr
    print(format_table(result), file=sys.stderr if to_stdout else sys.stdout)
    if to_stdout:
        print(json.dumps(to_json(result), indent=2))
    elif args.json is not None:
        write_json(args.json, result)
    return 0
