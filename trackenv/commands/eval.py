"""``trackenv eval``: evaluate a folder of tracking results against a folder of labels.

``--category`` is the object class of the labels that is evaluated (its neighbouring classes
and DontCare as ``docs/evaluation-spec.md`` says). ``--seqmap-last`` reads the map's last column as
the last frame (``inclusive``, V2V4Real) or a frame count (``count``, KITTI); ``auto`` decides
from the label files (:mod:`trackenv.data.seqmap`). Only the frames a sequence has are
evaluated; a result line past them is an error. (KITTI's devkit counts one frame more per
sequence on its own maps, which changes FAR and MODP only: ``--seqmap-last inclusive``
reproduces its digits.) ``--metric nuscenes`` (or ``kitti,nuscenes``) gives nuscenes-devkit's
tracking metrics per class of the files and their mean (``docs/metrics.md``).

``--json FILE`` is written atomically (:func:`trackenv.metrics.write_json`) and starts with
``"format": "trackenv.eval/1"``. Refused before the evaluation: a ``FILE`` that is an input
(the seqmap) or lies inside the tracks or labels folder, and an existing ``FILE`` without that
marker (eval replaces only a JSON it wrote).

The result's ``warnings`` (:mod:`trackenv.metrics.result_checks`: tied or unranked scores,
results of another class, sequences without output) go to stderr as ``trackenv eval: warning:``
lines and into the JSON; under ``reference`` a line says how many output boxes the 2D-height
rule ignored (``height_ignored_boxes``).
"""

from __future__ import annotations

import argparse
import errno
import json
import sys
from pathlib import Path

from trackenv.commands.output_folders import check_file_out
from trackenv.data.seqmap import SEQMAP_LAST, resolve_seqmap
from trackenv.metrics import (
    CATEGORIES,
    DEVKIT_CLASS_RANGE,
    JSON_FORMAT,
    PROTOCOLS,
    NuscParams,
    eval_json,
    evaluate_folders,
    format_nuscenes_table,
    format_table,
    write_json,
)
from trackenv.metrics.result_checks import height_rule_note

HELP = "evaluate tracking results (AMOTA, AMOTP, sAMOTA, MOTA, MT, ML, IDS, FRAG, ...)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tracks", required=True, help="folder of result files NNNN.txt")
    parser.add_argument("--labels", required=True, help="folder of label files NNNN.txt")
    parser.add_argument("--seqmap", default=None,
                        help="sequence map (default: seqmap.txt in the labels folder)")
    parser.add_argument("--seqmap-last", choices=SEQMAP_LAST, default="auto",
                        help="the map's last column: inclusive (the last frame, V2V4Real),"
                             " count (the number of frames, KITTI), auto (from the labels)")
    parser.add_argument("--protocol", choices=sorted(PROTOCOLS), default="reference",
                        help="reference: the published protocol; strict: no 2D-height rule")
    parser.add_argument("--category", choices=sorted(CATEGORIES), default="car",
                        help="object class of the labels that is evaluated (default car)")
    parser.add_argument("--iou-threshold", type=float, default=0.25,
                        help="3D IoU needed for a match (default 0.25)")
    parser.add_argument("--metric", default="kitti",
                        help="metric sets, comma separated: kitti (the AB3DMOT / KITTI set,"
                             " default), nuscenes (nuscenes-devkit's, every class of the files)")
    parser.add_argument("--nuscenes-range", action="store_true",
                        help="nuscenes: drop boxes beyond the devkit's class ranges (BEV"
                             " distance from the sensor origin)")
    parser.add_argument("--json", default=None,
                        help="also write the metrics here (fractions, integer counts); '-':"
                             " to stdout (the table then goes to stderr)")


_MAX_JSON_BYTES = 16 * 2**20  # eval's JSON is a few kB; a bigger file is not one


def check_json_target(path, inputs=(), files=()) -> None:
    """Raise, before the evaluation, the ``OSError`` that writing ``--json path`` would raise,
    or ``ValueError`` for a ``path`` inside an input folder (``inputs``), an input file
    (``files``) or an existing file that eval did not write (:func:`written_by_eval`)."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder, --json needs a file", str(path))
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, "is not a folder", str(parent))
    check_file_out("--json", path, inputs, files)
    if (path.exists() or path.is_symlink()) and not written_by_eval(path):
        raise ValueError(f"--json {path} exists and is not a JSON trackenv eval wrote (no"
                         f" \"format\": \"{JSON_FORMAT}\"): it is never overwritten; choose a"
                         " new file")


def written_by_eval(path) -> bool:
    """Whether ``path`` is a regular file holding a JSON object with eval's ``format`` marker."""
    path = Path(path)
    try:
        if not path.is_file() or path.stat().st_size > _MAX_JSON_BYTES:
            return False
        payload = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(payload, dict) and payload.get("format") == JSON_FORMAT


def run(args: argparse.Namespace) -> int:
    to_stdout = args.json == "-"
    path = args.seqmap if args.seqmap is not None else Path(args.labels) / "seqmap.txt"
    if args.json is not None and not to_stdout:
        check_json_target(args.json, [args.tracks, args.labels], [path])
    seqmap, convention = resolve_seqmap(path, args.seqmap_last, [args.labels])
    result = evaluate_folders(
        args.tracks, args.labels, seqmap=seqmap, protocol=args.protocol,
        iou_threshold=args.iou_threshold, category=args.category,
        warn=lambda line: print(f"trackenv eval: warning: {line}", file=sys.stderr),
        metrics=args.metric,
        nuscenes=NuscParams(class_range=DEVKIT_CLASS_RANGE if args.nuscenes_range else None),
    )
    # with --json - the JSON alone goes to stdout (for pipes) and the table to stderr
    screen = sys.stderr if to_stdout else sys.stdout
    if "AMOTA" in result:
        print(format_table(result), file=screen)
    if "nuscenes" in result:
        print(format_nuscenes_table(result["nuscenes"]), file=screen)
    print(f"sequence map: {path}, last column read as {convention}"
          + (" (detected)" if args.seqmap_last == "auto" else ""), file=screen)
    note = height_rule_note(result)
    if note is not None:
        print(note, file=screen)
    if to_stdout:
        print(json.dumps(eval_json(result), indent=2))
    elif args.json is not None:
        write_json(args.json, result)
    return 0
