"""The boxes of the nuScenes tracking evaluation, prepared as nuscenes-devkit 1.2.0 prepares them
(``filter_eval_boxes``, ``create_tracks``), from KITTI-format tables (numpy).

A box of type ``T`` (every type but DontCare) is of class ``T.lower()``; a track is a
(sequence, class, id); boxes are camera style ``h w l x y z ry`` and ``(x, z)`` is the ground
plane. In the devkit's order:

1. with a class range (optional): ground-truth and tracker boxes whose BEV distance from the
   sensor origin is not below their class's range are dropped (the devkit's
   ``ego_dist < class_range``, ``ego_dist = sqrt(x^2 + z^2)``);
2. each tracker box takes its track's mean score (``np.mean`` over the track's boxes in frame
   order);
3. every track, ground truth and tracker, is filled in over its missing frames: for a frame ``f``
   between the track's frames ``a < f < b``, ``r = (b - f) / (b - a)`` and the centre (and
   score) ``(1 - r) v_a + r v_b`` (the devkit's weights, written as it writes them);
4. in a frame, the boxes come in file order, the filled-in ones after them in the order their
   tracks first appear.

The candidate pairs of a class are its same-frame (ground truth, tracker) pairs whose BEV centre
distance is below ``dist_threshold``; the distance is computed as the devkit computes it
(scikit-learn's ``euclidean_distances``: ``d^2 = -2 g.t + |g|^2 + |t|^2``, clipped at 0).
"""

from __future__ import annotations

import types
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from trackenv.data.v2v4real import SeqMapEntry, TrackTable
from trackenv.metrics.matching import same_frame_pairs

__all__ = ["DEVKIT_CLASS_RANGE", "NuscParams", "ClassBoxes", "class_names", "prepare_classes"]

DONTCARE = "dontcare"
# the devkit's tracking_nips_2019 class ranges (metres)
DEVKIT_CLASS_RANGE = types.MappingProxyType({
    "car": 50.0, "truck": 50.0, "bus": 50.0, "trailer": 50.0, "pedestrian": 40.0,
    "motorcycle": 40.0, "bicycle": 40.0,
})


@dataclass(frozen=True)
class NuscParams:
    """The nuScenes tracking evaluation's settings (defaults: the devkit's tracking_nips_2019)."""

    dist_threshold: float = 2.0  # metres: a match needs a BEV centre distance below it
    min_recall: float = 0.1  # the lowest recall point
    num_thresholds: int = 40  # recall points from min_recall to 1
    class_range: Mapping[str, float] | None = None  # metres per class; None: no range filter
    classes: tuple[str, ...] | None = None  # the classes evaluated; None: every class seen
    sample_period: float = 0.5  # seconds per frame in TID and LGD (the devkit's 2 Hz)

    def __post_init__(self):
        if not self.dist_threshold > 0.0:
            raise ValueError(f"dist_threshold must be > 0 ({self.dist_threshold!r})")
        if not 0.0 <= self.min_recall < 1.0:
            raise ValueError(f"min_recall must be in [0, 1) ({self.min_recall!r})")
        if self.num_thresholds < 2:
            raise ValueError(f"num_thresholds must be >= 2 ({self.num_thresholds!r})")
        if not self.sample_period > 0.0:
            raise ValueError(f"sample_period must be > 0 ({self.sample_period!r})")
        if self.class_range is not None:
            bad = [k for k, v in self.class_range.items() if not float(v) > 0.0]
            if bad:
                raise ValueError(f"class_range of {bad[0]!r} must be > 0"
                                 f" ({self.class_range[bad[0]]!r})")
            ranges = {str(k).lower(): float(v) for k, v in self.class_range.items()}
            object.__setattr__(self, "class_range", types.MappingProxyType(ranges))
        if self.classes is not None:
            classes = tuple(str(c).lower() for c in self.classes)
            if DONTCARE in classes:
                raise ValueError(f"classes cannot hold DontCare (regions, not objects)"
                                 f" ({classes!r})")
            object.__setattr__(self, "classes", classes)


@dataclass(frozen=True)
class ClassBoxes:
    """One class's boxes of a run (frames numbered globally across sequences), sorted by frame
    in the devkit's order.

    Ground truth (``G`` boxes): ``gt_frame (G,)``, ``gt_obj (G,)`` the object (track) index
    ``0..n_obj-1``. Tracker (``T`` boxes): ``trk_frame (T,)``, ``trk_hyp (T,)`` the track index
    ``0..n_hyp-1``, ``trk_score (T,)``. Candidate pairs (``P``), sorted by frame, ground truth,
    tracker: ``pair_gt (P,)``, ``pair_trk (P,)``, ``pair_dist (P,)`` (metres).
    """

    name: str
    n_frames: int
    gt_frame: np.ndarray
    gt_obj: np.ndarray
    n_obj: int
    trk_frame: np.ndarray
    trk_hyp: np.ndarray
    n_hyp: int
    trk_score: np.ndarray
    pair_gt: np.ndarray
    pair_trk: np.ndarray
    pair_dist: np.ndarray


def class_names(tables: list[TrackTable]) -> list[str]:
    """The sorted classes (lower-cased types, DontCare excluded) of the tables."""
    seen = set()
    for table in tables:
        seen.update(np.char.lower(np.unique(np.asarray(table.type, dtype=str))).tolist())
    return sorted(seen - {DONTCARE})


def _rows(table: TrackTable, entry: SeqMapEntry, what: str, params: NuscParams,
          names: list[str]) -> dict:
    """The rows of one sequence whose class is one of ``names`` (file order), range-filtered;
    ``cls`` as the index into ``names``."""
    uniq, inverse = np.unique(np.asarray(table.type, dtype=str), return_inverse=True)
    lookup = {c: i for i, c in enumerate(names)}
    code = np.array([lookup.get(c, -1) for c in np.char.lower(uniq).tolist()],
                    dtype=np.int64)[inverse.ravel()]
    keep = code >= 0
    bad = np.flatnonzero(keep & ((table.frame < entry.first) | (table.frame > entry.last)))
    if bad.size:
        raise ValueError(f"sequence {entry.name}: {what} frame {int(table.frame[bad[0]])}"
                         f" outside the sequence map's {entry.first}..{entry.last}")
    bad = np.flatnonzero(keep & (table.track_id < 0))
    if bad.size:
        raise ValueError(f"sequence {entry.name}: {what} box {int(bad[0])} (frame"
                         f" {int(table.frame[bad[0]])}) has track id"
                         f" {int(table.track_id[bad[0]])}; the nuScenes metrics need ids >= 0")
    x, z = table.box3d[:, 3], table.box3d[:, 5]
    if params.class_range is not None:
        limit = np.array([params.class_range[c] for c in names] + [np.inf])[code]
        keep &= np.sqrt(x * x + z * z) < limit  # ego_dist = sqrt(x^2 + z^2) < range
    return {"frame": table.frame[keep] - entry.first, "cls": code[keep],
            "id": table.track_id[keep], "x": x[keep], "z": z[keep], "score": table.score[keep]}


def _track_index(*keys: np.ndarray) -> tuple[np.ndarray, int]:
    """Index ``0..n-1`` of each row's distinct key tuple -> ``(N,)``, n."""
    if keys[0].size == 0:
        return np.zeros(0, dtype=np.int64), 0
    _, index = np.unique(np.stack(keys, axis=1), axis=0, return_inverse=True)
    index = index.ravel()
    return index, int(index.max()) + 1


def _track_means(track: np.ndarray, frame: np.ndarray, score: np.ndarray) -> np.ndarray:
    """Each box's track mean score, ``np.mean`` over the track's boxes in frame order."""
    if track.size == 0:
        return score.copy()
    order = np.lexsort((frame, track))
    bounds = np.flatnonzero(np.diff(track[order])) + 1
    means = np.array([np.mean(part) for part in np.split(score[order], bounds)])
    return means[track]


def _fill_in(cols: dict, track: np.ndarray) -> dict:
    """The boxes that fill in the tracks' missing frames, ordered after the frame's own boxes.

    ``cols``: the run's boxes sorted by (frame, file order). Adds ``order`` (the box's place in
    its frame: file order, then the filled-in boxes by their track's first appearance)."""
    n = track.size
    first = np.full(int(track.max(initial=-1)) + 1, n, dtype=np.int64)
    np.minimum.at(first, track, np.arange(n))  # rank of a track: its first box
    by_track = np.lexsort((cols["frame"], track))
    a, b = by_track[:-1], by_track[1:]
    gap = np.where(track[a] == track[b], cols["frame"][b] - cols["frame"][a], 1)
    reps = gap - 1
    left, right = np.repeat(a, reps), np.repeat(b, reps)
    step = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps) + 1
    f_a, f_b = cols["frame"][left], cols["frame"][right]
    f = f_a + step
    r = (f_b - f) / (f_b - f_a)  # the devkit's right_ratio
    filled = {k: v[left] for k, v in cols.items()}
    filled["frame"] = f
    for k in ("x", "z", "score"):
        filled[k] = (1.0 - r) * cols[k][left] + r * cols[k][right]  # (1 - r) v_a + r v_b
    out = {k: np.concatenate([cols[k], filled[k]]) for k in cols}
    out["order"] = np.concatenate([np.arange(n), n + first[track[left]]])
    return out


def _first_frame(seqmap: list[SeqMapEntry], s: int) -> int:
    """The global number of sequence ``s``'s first frame."""
    return sum(e.num_frames for e in seqmap[:s])


def _prepare(tables: dict[str, TrackTable], seqmap: list[SeqMapEntry], what: str,
             params: NuscParams, names: list[str], tracker: bool) -> dict:
    """All boxes of the run (global frames), scores averaged, tracks filled in, devkit order."""
    parts, offset = [], 0
    for s, entry in enumerate(seqmap):
        if entry.name not in tables:
            raise ValueError(f"sequence {entry.name} of the sequence map has no {what}")
        rows = _rows(tables[entry.name], entry, what, params, names)
        rows["frame"] = rows["frame"] + offset
        rows["seq"] = np.full(rows["frame"].size, s)
        parts.append(rows)
        offset += entry.num_frames
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    cols = {k: v[np.argsort(cols["frame"], kind="stable")] for k, v in cols.items()}
    track, _ = _track_index(cols["seq"], cols["cls"], cols["id"])
    by_track = np.lexsort((cols["frame"], track))
    twice = np.flatnonzero((np.diff(track[by_track]) == 0)
                           & (np.diff(cols["frame"][by_track]) == 0))
    if twice.size:
        i = by_track[twice[0]]
        entry = seqmap[int(cols["seq"][i])]
        frame = int(cols["frame"][i]) - _first_frame(seqmap, int(cols["seq"][i])) + entry.first
        raise ValueError(f"sequence {entry.name}: {what} track {int(cols['id'][i])}"
                         f" ({names[cols['cls'][i]]}) has two boxes in frame {frame}")
    if tracker:
        cols["score"] = _track_means(track, cols["frame"], cols["score"])
    cols["track"] = track
    cols = _fill_in(cols, track)
    order = np.lexsort((cols["order"], cols["frame"]))
    return {k: v[order] for k, v in cols.items()}


def _bev_distance(gx, gz, tx, tz) -> np.ndarray:
    """scikit-learn's ``euclidean_distances`` of centre pairs, as the devkit calls it."""
    d2 = -2.0 * (gx * tx + gz * tz)  # -2 g.t
    d2 += gx * gx + gz * gz  # + |g|^2
    d2 += tx * tx + tz * tz  # + |t|^2
    return np.sqrt(np.maximum(d2, 0.0))


def prepare_classes(tracks: dict[str, TrackTable], labels: dict[str, TrackTable],
                    seqmap: list[SeqMapEntry], params: NuscParams) -> dict[str, ClassBoxes]:
    """Each evaluated class's :class:`ClassBoxes` (the classes of ``params.classes``, else every
    class of the labels and tracks), in sorted order."""
    if not seqmap:
        raise ValueError("the sequence map is empty")
    names = (sorted(set(params.classes)) if params.classes is not None else
             class_names([*labels.values(), *tracks.values()]))
    if params.class_range is not None:
        missing = [c for c in names if c not in params.class_range]
        if missing:
            raise ValueError(f"class_range has no range for class {missing[0]!r}")
    gt = _prepare(labels, seqmap, "labels", params, names, tracker=False)
    trk = _prepare(tracks, seqmap, "tracks", params, names, tracker=True)
    n_frames = sum(e.num_frames for e in seqmap)
    out = {}
    for c, name in enumerate(names):
        g = {k: v[gt["cls"] == c] for k, v in gt.items()}
        t = {k: v[trk["cls"] == c] for k, v in trk.items()}
        obj, n_obj = _track_index(g["track"])
        hyp, n_hyp = _track_index(t["track"])
        ig, it = same_frame_pairs(g["frame"], t["frame"], n_frames)
        dist = _bev_distance(g["x"][ig], g["z"][ig], t["x"][it], t["z"][it])
        near = dist < params.dist_threshold  # the devkit: distances >= dist_th_tp -> nan
        out[name] = ClassBoxes(
            name=name, n_frames=n_frames, gt_frame=g["frame"], gt_obj=obj, n_obj=n_obj,
            trk_frame=t["frame"], trk_hyp=hyp, n_hyp=n_hyp, trk_score=t["score"],
            pair_gt=ig[near], pair_trk=it[near], pair_dist=dist[near],
        )
    return out
