"""Padded sequence data of the envs: :class:`TrackData` and its loaders.

``N`` sequences of ``T`` frames, ``C`` CAVs and at most ``D`` detections per CAV per frame, as
padded tensors with masks (the V2V4Real files or a synthetic scenario); :meth:`TrackData.padded`
fixes ``D`` and :meth:`TrackData.with_features` precomputes the positional features, so that an
env step only indexes them.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from trackenv.data import synthetic
from trackenv.data.v2v4real import (
    DetectionTable,
    SeqMapEntry,
    TrackTable,
    load_detection_folders,
    load_label_folder,
    read_seqmap,
)
from trackenv.features import positional_feature
from trackenv.sequence import pad_detections

__all__ = ["TrackData", "load_v2v4real", "from_scenario", "default_data", "load_data"]

_POSE_DIM = 4
_DONTCARE = "dontcare"

@dataclass(frozen=True)
class TrackData:
    """``N`` sequences as padded tensors (``T`` frames, ``C`` CAVs, ``D`` detections, ``G`` labels).

    | field | shape | meaning |
    |---|---|---|
    | ``boxes`` | ``(N, T, C, D, 7)`` | detections, internal order, receiver's frame |
    | ``score``, ``det_mask`` | ``(N, T, C, D)`` | scores; real detections |
    | ``row`` | ``(N, T, C, D)`` int64 | row in the CAV tables concatenated (-1: padding) |
    | ``pose`` | ``(N, T, C, 4)`` | CAV pose ``(tx, ty, tz, yaw)`` as the receiver knows it |
    | ``pose_valid`` | ``(N, T, C)`` bool | whether the pose is known |
    | ``bev`` | ``(N, T, C, D, ch, S, S)`` or None | BEV map per detection |
    | ``gt_boxes`` | ``(N, T, G, 7)`` | ground truth, internal order |
    | ``gt_mask`` | ``(N, T, G)`` bool | real labels (DontCare rows left out) |
    | ``length`` | ``(N,)`` int64 | frames of each sequence |
    | ``pos``, ``pos_valid`` | ``(N, T, C, D, 18)`` or None | positional features
    (:meth:`with_features`) |

    ``entries`` are the sequence-map entries, ``tables`` each sequence's detection tables (CAV
    order), ``cav_names`` the CAVs' folder names.
    """

    entries: tuple[SeqMapEntry, ...]
    cav_names: tuple[str, ...]
    tables: tuple[tuple[DetectionTable, ...], ...]
    length: torch.Tensor
    boxes: torch.Tensor
    score: torch.Tensor
    det_mask: torch.Tensor
    row: torch.Tensor
    pose: torch.Tensor
    pose_valid: torch.Tensor
    gt_boxes: torch.Tensor
    gt_mask: torch.Tensor
    bev: torch.Tensor | None = None
    pos: torch.Tensor | None = None
    pos_valid: torch.Tensor | None = None

    @property
    def num_sequences(self) -> int:
        return len(self.entries)

    @property
    def num_cavs(self) -> int:
        return self.det_mask.shape[2]

    @property
    def max_detections(self) -> int:
        return self.det_mask.shape[3]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.entries)

    def to(self, dtype: torch.dtype) -> TrackData:
        """The same data with float tensors in ``dtype``."""
        fields = {f: getattr(self, f).to(dtype) for f in ("boxes", "score", "pose", "gt_boxes")}
        for f in ("bev", "pos"):
            if getattr(self, f) is not None:
                fields[f] = getattr(self, f).to(dtype)
        return _replace(self, **fields)

    def with_features(self) -> TrackData:
        """The same data with ``pos``, ``pos_valid`` ``(N, T, C, D, 18)`` computed once
        (:func:`trackenv.features.positional_feature`, in the data's dtype): an env step then
        only indexes them."""
        pos, valid = positional_feature(self.boxes, self.pose.unsqueeze(-2),
                                        self.pose_valid.unsqueeze(-1))
        return _replace(self, pos=pos.to(self.boxes.dtype), pos_valid=valid)

    def padded(self, max_detections: int) -> TrackData:
        """The same data padded to ``D = max_detections`` detections per CAV and frame; raises
        ValueError naming the first frame with more detections."""
        count = self.det_mask.sum(-1)  # (N, T, C)
        if int(count.max()) > max_detections:
            i, t, c = (int(v) for v in (count > max_detections).nonzero()[0])
            entry = self.entries[i]
            raise ValueError(f"sequence {entry.name} frame {entry.first + t} CAV "
                             f"{self.cav_names[c]!r}: {int(count[i, t, c])} detections, more "
                             f"than max_detections = {max_detections}")
        extra = max_detections - self.max_detections
        if extra <= 0:
            return self
        fields = {"row": -1, "det_mask": False, "score": 0.0, "boxes": 0.0, "bev": 0.0,
                  "pos": 0.0, "pos_valid": False}
        return _replace(self, **{f: _pad_dim3(getattr(self, f), extra, v)
                                 for f, v in fields.items() if getattr(self, f) is not None})


def _pad_dim3(x: torch.Tensor, extra: int, value) -> torch.Tensor:
    """``x (N, T, C, D, ...)`` with ``extra`` entries of ``value`` appended along ``D``."""
    pad = torch.full(x.shape[:3] + (extra,) + x.shape[4:], value, dtype=x.dtype)
    return torch.cat([x, pad], 3)


def _replace(data: TrackData, **changes) -> TrackData:
    return dataclasses.replace(data, **changes)


def _pad_labels(entries: Sequence[SeqMapEntry], labels: Sequence[TrackTable]):
    """Labels as one CAV's detections, padded like them: ``(N, T, G, 7)`` and ``(N, T, G)``."""
    rows = []
    for entry, lab in zip(entries, labels, strict=True):
        keep = (lab.track_id >= 0) & np.array([_DONTCARE not in str(t).lower() for t in lab.type],
                                               dtype=bool).reshape(-1)
        n = int(keep.sum())
        table = DetectionTable(frame=lab.frame[keep], type=np.zeros(n, dtype=np.int64),
                               box2d=lab.box2d[keep].reshape(-1, 4), score=np.zeros(n),
                               box3d=lab.box3d[keep].reshape(-1, 7), alpha=lab.alpha[keep])
        rows.append((entry, [table]))
    padded = pad_detections(rows)
    return padded.boxes[:, :, 0].transpose(0, 1), padded.mask[:, :, 0].transpose(0, 1)


def _build(entries, cav_names, tables, labels, *, pose=None, pose_valid=None, bev=None
           ) -> TrackData:
    """Pad per-sequence tables into a :class:`TrackData` (float64)."""
    batch = pad_detections(list(zip(entries, tables, strict=True)))
    n, t_max, c = len(entries), batch.boxes.shape[0], batch.num_cavs
    gt_boxes, gt_mask = _pad_labels(entries, labels)
    if pose is None:
        pose = torch.zeros(n, t_max, c, _POSE_DIM, dtype=torch.float64)
        pose_valid = torch.zeros(n, t_max, c, dtype=torch.bool)
        pose_valid[:, :, 0] = True  # the receiver's own pose is the identity
    return TrackData(
        entries=tuple(entries), cav_names=tuple(cav_names),
        tables=tuple(tuple(t) for t in tables),
        length=torch.as_tensor(batch.num_frames, dtype=torch.int64),
        boxes=batch.boxes.transpose(0, 1).contiguous(),
        score=batch.score.transpose(0, 1).contiguous(),
        det_mask=batch.mask.transpose(0, 1).contiguous(),
        row=batch.row.transpose(0, 1).contiguous(),
        pose=pose, pose_valid=pose_valid, gt_boxes=gt_boxes.contiguous(),
        gt_mask=gt_mask.contiguous(),
        bev=None if bev is None else bev(batch.row.transpose(0, 1)),
    )


def load_v2v4real(data_root, *, split: str = "test", cavs: Sequence[str] = ("ego", "1"),
                  detector: str = "pointpillars") -> TrackData:
    """The V2V4Real files: ``data_root/detections/<detector>/<split>/<cav>/NNNN.txt`` per CAV
    (receiver first) and ``data_root/labels/<split>/``. No CAV poses and no BEV maps: only the
    receiver's pose (the identity) is known."""
    root = Path(data_root)
    if not cavs:
        raise ValueError("cavs must name at least one CAV folder")
    seqmap = read_seqmap(root / "labels" / split / "seqmap.txt")
    folders = [root / "detections" / detector / split / c for c in cavs]
    dets = load_detection_folders(folders, seqmap)
    labels = load_label_folder(root / "labels" / split, seqmap)
    return _build(seqmap, cavs, [dets[e.name] for e in seqmap], [labels[e.name] for e in seqmap])


def from_scenario(scenario) -> TrackData:
    """A synthetic :class:`trackenv.data.synthetic.Scenario`: detections, labels, the poses as
    the receiver estimates them (all known) and one BEV map per detection."""
    seqs = scenario.sequences
    entries = scenario.seqmap
    n, t_max, c = len(seqs), max(s.num_frames for s in seqs), seqs[0].num_cavs
    pose = torch.zeros(n, t_max, c, _POSE_DIM, dtype=torch.float64)
    pose_valid = torch.zeros(n, t_max, c, dtype=torch.bool)
    for i, s in enumerate(seqs):
        cav_pose = torch.from_numpy(np.asarray(s.cav_pose, dtype=np.float64))  # (C, T, 4)
        pose[i, :s.num_frames] = cav_pose.transpose(0, 1)
        pose_valid[i, :s.num_frames] = True
    maps = [np.concatenate([d.bev for d in s.cav]) for s in seqs]

    def bev(row: torch.Tensor) -> torch.Tensor:
        shape = maps[0].shape[1:]
        out = torch.zeros(row.shape + shape, dtype=torch.float64)
        for i, m in enumerate(maps):
            r = row[i]
            valid = r >= 0
            out[i][valid] = torch.from_numpy(m.astype(np.float64))[r[valid]]
        return out

    return _build(entries, scenario.cav_names, [list(s.detections) for s in seqs],
                  [s.labels for s in seqs], pose=pose, pose_valid=pose_valid, bev=bev)


@functools.lru_cache(maxsize=4)
def default_data(*, seed: int = 0, split: str = "train") -> TrackData:
    """The embedded synthetic scenario (:func:`trackenv.data.synthetic.generate`, defaults);
    cached (the data is never modified)."""
    return from_scenario(synthetic.generate(synthetic.SynthConfig(), seed=seed, split=split))


def load_data(*, data_root=None, split: str | None = None, cavs: Sequence[str] = ("ego", "1"),
              detector: str = "pointpillars", data_seed: int = 0) -> TrackData:
    """The envs' data: the V2V4Real files under ``data_root``, else the embedded synthetic
    scenario drawn with ``data_seed``; split ``train`` by default."""
    if data_root is not None:
        return load_v2v4real(data_root, split=split or "train", cavs=tuple(cavs),
                             detector=detector)
    return default_data(seed=data_seed, split=split or "train")

