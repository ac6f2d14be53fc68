"""``trackenv plot``: a bird's-eye PNG of one frame (ground truth, each CAV's detections, tracks).

The ego frame is drawn with ``x`` (forward) to the right and ``z`` (left) up; boxes use the files'
heading ``(cos ry, sin ry)`` in the ``(x, z)`` plane. Works on synthetic data (``trackenv synth``,
which adds the CAV poses) and on the V2V4Real files (``--detector pointpillars``, one folder per
CAV, or ``--detector cobevt`` / ``late_fusion``, one folder). Tracks are result files
``NNNN.txt``, each labelled with its id above its box; if ``NNNN.npz`` with ``frame (N,)``,
``track_id (N,)`` and ``P (N, 10, 10)`` (or ``P_xz (N, 2, 2)``) lies beside one (``trackenv track
--save-covariance`` writes it), each track gets its 2-sigma position-covariance ellipse.
``--video`` writes every frame of the sequence as an animated GIF or an MP4 (by ``--out``'s
suffix; MP4 through ffmpeg: the ``imageio-ffmpeg`` package, or ``ffmpeg`` on ``PATH``), into a
partial file renamed at the end.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trackenv.commands import exits_on_interrupt
from trackenv.data.v2v4real import (
    DataFormatError,
    TrackTable,
    read_detections,
    read_seqmap,
    read_tracking,
)
from trackenv.envs.render import CAV_COLOURS, box_corners, finish_axes, video_writer

HELP = ("draw one frame (ground truth, detections per CAV, tracks) as a bird's-eye PNG, or a"
        " sequence as a GIF or MP4 (--video)")

_ELLIPSE_SIGMA = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="data folder (labels/, detections/)")
    parser.add_argument("--split", default="test", help="split (default test)")
    parser.add_argument("--detector", default=None,
                        help="detector folder under detections/ (V2V4Real: pointpillars, with"
                             " one folder per CAV, or cobevt / late_fusion, one folder);"
                             " synthetic data has none")
    parser.add_argument("--sequence", default=None, help="sequence name (default: the first)")
    parser.add_argument("--frame", type=int, default=None,
                        help="frame (default: the middle of the sequence)")
    parser.add_argument("--tracks", default=None, help="folder of tracking results NNNN.txt")
    parser.add_argument("--range", type=float, nargs=2, default=(100.0, 50.0),
                        metavar=("X", "Z"), help="half extents drawn (default 100 50 m)")
    parser.add_argument("--video", action="store_true",
                        help="draw every frame of the sequence into a video: --out NAME.gif"
                             " (animated GIF) or NAME.mp4 (H.264, needs imageio-ffmpeg)")
    parser.add_argument("--fps", type=int, default=10, help="frames per second of --video")
    parser.add_argument("--out", required=True,
                        help="PNG (or GIF / MP4 with --video) to write")


def ellipse_points(mean: np.ndarray, cov: np.ndarray, *, sigma: float = _ELLIPSE_SIGMA,
                   n: int = 48) -> np.ndarray:
    """``(M, n, 2)`` points of the ``sigma`` ellipses of ``cov (M, 2, 2)`` around ``mean``
    ``(M, 2)``."""
    vals, vecs = np.linalg.eigh(cov)
    t = np.linspace(0.0, 2.0 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)], axis=-1)  # (n, 2)
    axes = vecs * (sigma * np.sqrt(np.maximum(vals, 0.0)))[:, None, :]
    return mean[:, None, :] + np.einsum("mij,nj->mni", axes, circle)


def _cav_folders(det_root: Path) -> list[Path]:
    """The CAV folders ``ego, 1, 2, ...`` of ``det_root``; a folder of ``NNNN.txt`` files with no
    CAV sub-folders (one detector, e.g. ``cobevt``) is its own single folder."""
    folders = [p for p in det_root.iterdir() if p.is_dir()] if det_root.is_dir() else []
    ego = [p for p in folders if p.name == "ego"]
    others = sorted((p for p in folders if p.name.isdigit()), key=lambda p: int(p.name))
    if not ego + others and det_root.is_dir() and any(det_root.glob("[0-9]*.txt")):
        return [det_root]
    return ego + others


def label_anchors(corners: np.ndarray) -> np.ndarray:
    """Where a box's id label goes: ``(N, 2)``, the top-most corner of each footprint
    ``(N, 4, 2)`` (labels sit above their boxes instead of on top of them)."""
    top = np.argmax(corners[:, :, 1], axis=1)
    return corners[np.arange(corners.shape[0]), top]


def _track_covariances(tracks_dir: Path, name: str, frame: int):
    path = tracks_dir / f"{name}.npz"
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as z:
        keep = z["frame"] == frame
        if "P_xz" in z.files:
            cov = z["P_xz"][keep]
        else:
            cov = z["P"][keep][:, [0, 2]][:, :, [0, 2]]
        return z["track_id"][keep], cov


@exits_on_interrupt("plot", "nothing written (a partial video is removed)")
def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(args.out)
    if not str(args.out).strip() or out.is_dir():
        raise ValueError(f"--out must name a PNG file, not a folder ({args.out!r})")
    data = Path(args.data)
    labels_dir = data / "labels" / args.split
    seqmap = read_seqmap(labels_dir / "seqmap.txt")
    entries = {e.name: e for e in seqmap}
    name = args.sequence if args.sequence is not None else seqmap[0].name
    if name not in entries:
        raise ValueError(f"sequence {name!r} is not in {labels_dir / 'seqmap.txt'}")
    entry = entries[name]
    frame = args.frame if args.frame is not None else (entry.first + entry.last) // 2
    if not entry.first <= frame <= entry.last:
        raise ValueError(f"frame {frame} outside {entry.first}..{entry.last} of sequence {name}")
    det_root = data / "detections" / (args.detector or "") / args.split
    cav_dirs = _cav_folders(det_root)
    if not cav_dirs:
        raise DataFormatError(det_root, None,
                              "no CAV detection folders (ego, 1, ...) and no NNNN.txt files")
    tables = _Tables(
        labels=read_tracking(labels_dir / f"{name}.txt", allow_score=False),
        detections=[(args.detector if f == det_root else f.name,
                     read_detections(f / f"{name}.txt")) for f in cav_dirs],
        tracks=None if args.tracks is None else read_tracking(Path(args.tracks) / f"{name}.txt"),
        pose_file=det_root / f"{name}.npz")

    writer = video_writer(out, args.fps) if args.video else None
    fig, ax = plt.subplots(figsize=(12, 6.5))
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.video:
        from matplotlib.animation import FuncAnimation

        frames = range(entry.first, entry.last + 1)
        animation = FuncAnimation(fig, lambda f: _draw_frame(ax, args, tables, entry, f),
                                  frames=frames, repeat=False)
        partial = out.with_name(f".{out.stem}.partial{out.suffix}")  # the writer's format
        try:
            animation.save(partial, writer=writer, dpi=60)
            os.replace(partial, out)
        finally:
            partial.unlink(missing_ok=True)
    else:
        _draw_frame(ax, args, tables, entry, frame)
        fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    print(f"wrote {out}")
    return 0


@dataclass(frozen=True)
class _Tables:
    """One sequence's tables, read once."""

    labels: TrackTable
    """ground truth"""
    detections: list
    """``(CAV folder name, DetectionTable)`` per CAV, receiver first"""
    tracks: TrackTable | None
    """tracking results (``--tracks``)"""
    pose_file: Path
    """``NNNN.npz`` with the CAV poses (synthetic data), if it exists"""


def _draw_frame(ax, args, tables: _Tables, entry, frame: int) -> None:
    """One frame into ``ax`` (cleared first): ground truth, detections, poses, tracks."""
    from matplotlib.patches import Polygon

    ax.clear()
    labels = tables.labels
    gt = labels.box3d[labels.frame == frame]
    for k, corners in enumerate(box_corners(gt)):
        ax.add_patch(Polygon(corners, closed=True, facecolor="tab:green", alpha=0.35,
                             edgecolor="darkgreen", lw=1.0,
                             label="ground truth" if k == 0 else None))
    for c, (cav, table) in enumerate(tables.detections):
        rows = table.frame == frame
        colour = CAV_COLOURS[c % len(CAV_COLOURS)]
        for k, (corners, score) in enumerate(zip(box_corners(table.box3d[rows]),
                                                 table.score[rows], strict=True)):
            ax.add_patch(Polygon(corners, closed=True, fill=False, edgecolor=colour,
                                 # opacity from the score clamped to [0, 1] (logits
                                 # above 1 draw opaque, below 0 faint)
                                 alpha=0.3 + 0.7 * float(np.clip(score, 0, 1)), lw=1.2,
                                 label=f"detections {cav}" if k == 0 else None))
    if tables.pose_file.is_file():
        with np.load(tables.pose_file, allow_pickle=False) as z:
            pose = z["cav_pose"][:, frame - entry.first]
        for c, (tx, _, tz, yaw) in enumerate(pose):
            colour = CAV_COLOURS[c % len(CAV_COLOURS)]
            ax.plot([tx], [tz], marker="o", ms=8, color=colour)
            ax.arrow(tx, tz, 4 * np.cos(yaw), 4 * np.sin(yaw), width=0.3, color=colour)
            ax.annotate(tables.detections[c][0] if c < len(tables.detections) else str(c),
                        (tx, tz), textcoords="offset points", xytext=(6, 6), color=colour)
    else:
        ax.plot([0.0], [0.0], marker="o", ms=8, color=CAV_COLOURS[0])
    if tables.tracks is not None:
        _draw_tracks(ax, Path(args.tracks), tables.tracks, entry.name, frame, args.range)
    finish_axes(ax, args.range, f"{Path(args.data).name} {args.split} sequence {entry.name}"
                f" frame {frame}", legend_size=8)


def _draw_tracks(ax, tracks_dir: Path, tracks: TrackTable, name: str, frame: int,
                 extent) -> None:
    """The frame's tracks (dashed, each labelled with its id above it) and, if saved, their
    position-covariance ellipses."""
    from matplotlib.patches import Polygon

    rows = tracks.frame == frame
    corners = box_corners(tracks.box3d[rows])
    x_half, z_half = extent
    for k, (c, anchor, tid) in enumerate(zip(corners, label_anchors(corners),
                                            tracks.track_id[rows], strict=True)):
        ax.add_patch(Polygon(c, closed=True, fill=False, edgecolor="tab:red", ls="--",
                             lw=1.4, label="tracks" if k == 0 else None))
        if abs(anchor[0]) <= x_half and abs(anchor[1]) <= z_half:
            ax.annotate(str(int(tid)), anchor, xytext=(0, 3), textcoords="offset points",
                        ha="center", va="bottom", fontsize=8, color="darkred",
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                              "alpha": 0.8})
    cov = _track_covariances(tracks_dir, name, frame)
    if cov is not None:
        ids, p_xz = cov
        centre = {int(t): b[[3, 5]] for t, b in zip(tracks.track_id[rows],
                                                     tracks.box3d[rows], strict=True)}
        have = [i for i, t in enumerate(ids) if int(t) in centre]
        if have:
            mean = np.stack([centre[int(ids[i])] for i in have])
            for k, pts in enumerate(ellipse_points(mean, p_xz[have])):
                ax.plot(pts[:, 0], pts[:, 1], color="tab:red", lw=0.8,
                        label=f"{_ELLIPSE_SIGMA:g}-sigma P" if k == 0 else None)
