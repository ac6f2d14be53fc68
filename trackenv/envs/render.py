"""Bird's-eye drawing of one frame: ground truth, each CAV's detections, tracks (matplotlib).

The drawing of ``trackenv plot`` and of the envs' ``render()``: the ego frame with ``x``
(forward) to the right and ``z`` (left) up; boxes in file order ``(h, w, l, x, y, z, ry)`` with
heading ``(cos ry, sin ry)`` in the ``(x, z)`` plane. matplotlib is imported on first use, with
off-screen (``Agg`` canvas) unless a window shows the frames (:class:`Window`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["BevFrame", "Window", "VIDEO_FORMATS", "box_corners", "draw", "finish_axes",
           "rgb_array", "video_writer"]

VIDEO_FORMATS = (".gif", ".mp4")  # animated GIF (Pillow), H.264 MP4 (ffmpeg)
CAV_COLOURS = ("tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
_FIGSIZE = (8.0, 4.5)
_DPI = 80


@dataclass(frozen=True)
class BevFrame:
    """What one frame's drawing shows (boxes in file order, ``(N, 7)``)."""

    gt: np.ndarray
    """ground-truth boxes ``(G, 7)``"""
    detections: Sequence[np.ndarray]
    """each CAV's detection boxes ``(D_c, 7)``, receiver first"""
    tracks: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    """output tracks ``(M, 7)``"""
    track_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """their ids ``(M,)``"""
    cav_names: Sequence[str] = ()
    """legend names of the CAVs (default ``0, 1, ...``)"""
    title: str = ""
    """the axes' title"""
    extent: tuple[float, float] = (100.0, 50.0)
    """half extents drawn in ``x`` and ``z`` (m)"""


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Footprint corners ``(N, 4, 2)`` in ``(x, z)`` of file-order boxes ``(N, 7)``
    ``(h, w, l, x, y, z, ry)``, heading ``(cos ry, sin ry)``."""
    w, length, x, z, ry = boxes[:, 1], boxes[:, 2], boxes[:, 3], boxes[:, 5], boxes[:, 6]
    c, s = np.cos(ry), np.sin(ry)
    local = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])  # (along, across)
    along = local[None, :, 0] * length[:, None]
    across = local[None, :, 1] * w[:, None]
    cx = x[:, None] + along * c[:, None] - across * s[:, None]
    cz = z[:, None] + along * s[:, None] + across * c[:, None]
    return np.stack([cx, cz], axis=-1)


def draw(ax, frame: BevFrame) -> None:
    """Draw ``frame`` into the matplotlib axes ``ax``."""
    from matplotlib.patches import Polygon

    for k, corners in enumerate(box_corners(np.asarray(frame.gt).reshape(-1, 7))):
        ax.add_patch(Polygon(corners, closed=True, facecolor="tab:green", alpha=0.35,
                             edgecolor="darkgreen", lw=1.0,
                             label="ground truth" if k == 0 else None))
    for c, boxes in enumerate(frame.detections):
        colour = CAV_COLOURS[c % len(CAV_COLOURS)]
        name = frame.cav_names[c] if c < len(frame.cav_names) else str(c)
        for k, corners in enumerate(box_corners(np.asarray(boxes).reshape(-1, 7))):
            ax.add_patch(Polygon(corners, closed=True, fill=False, edgecolor=colour, lw=1.2,
                                 label=f"detections {name}" if k == 0 else None))
    tracks = np.asarray(frame.tracks).reshape(-1, 7)
    for k, (corners, tid) in enumerate(zip(box_corners(tracks), frame.track_ids, strict=True)):
        ax.add_patch(Polygon(corners, closed=True, fill=False, edgecolor="tab:red", ls="--",
                             lw=1.4, label="tracks" if k == 0 else None))
        ax.annotate(str(int(tid)), corners.mean(axis=0), color="tab:red", fontsize=7)
    finish_axes(ax, frame.extent, frame.title, legend_size=7)


def finish_axes(ax, extent, title: str, *, legend_size: int) -> None:
    """The bird's-eye frame: ``extent = (x_half, z_half)`` metres around the receiver, equal
    aspect, grid, axis labels, ``title``, and the legend where anything is labelled."""
    x_half, z_half = extent
    ax.set_xlim(-x_half, x_half)
    ax.set_ylim(-z_half, z_half)
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3)
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("z left (m)")
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right", fontsize=legend_size)


def rgb_array(frame: BevFrame) -> np.ndarray:
    """The drawing as an ``(H, W, 3)`` uint8 image (off-screen, Agg)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=_FIGSIZE, dpi=_DPI)
    canvas = FigureCanvasAgg(fig)
    draw(fig.add_subplot(), frame)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


class Window:
    """A window showing frames one after another (``render_mode="human"``; pyplot's backend)."""

    def __init__(self):
        import matplotlib.pyplot as plt

        self._plt = plt
        self._fig, self._ax = plt.subplots(figsize=_FIGSIZE)

    def __call__(self, frame: BevFrame, *, pause: float = 0.05) -> None:
        self._ax.clear()
        draw(self._ax, frame)
        self._plt.pause(pause)

    def close(self) -> None:
        self._plt.close(self._fig)


def _ffmpeg() -> str:
    """The ffmpeg binary: imageio-ffmpeg's bundled one, else ``ffmpeg`` on ``PATH``."""
    import shutil

    try:
        import imageio_ffmpeg
    except ImportError:
        found = shutil.which("ffmpeg")
        if found is None:
            raise ValueError("writing MP4 needs ffmpeg: pip install imageio-ffmpeg (or put"
                             " ffmpeg on PATH), or write a .gif") from None
        return found
    return imageio_ffmpeg.get_ffmpeg_exe()


def video_writer(path, fps: int):
    """A ``matplotlib.animation`` writer for ``path`` by its suffix (:data:`VIDEO_FORMATS`):
    ``.gif`` (``PillowWriter``) or ``.mp4`` (``FFMpegWriter``, H.264 in yuv420p, the format
    browsers and players take). ValueError for another suffix or without ffmpeg."""
    import matplotlib
    from matplotlib.animation import FFMpegWriter, PillowWriter

    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_FORMATS:
        raise ValueError(f"{path}: a video is {' or '.join(VIDEO_FORMATS)}, not {suffix!r}")
    if fps < 1:
        raise ValueError(f"--fps must be >= 1 ({fps})")
    if suffix == ".gif":
        return PillowWriter(fps=fps)
    matplotlib.rcParams["animation.ffmpeg_path"] = _ffmpeg()
    return FFMpegWriter(fps=fps, codec="h264")  # matplotlib: even frame sizes, yuv420p
