"""The one padded-data container: :class:`TrackData` (``N`` sequences as padded tensors with
masks: detections, labels, poses, ages), :func:`pad_detections` that builds it from detection
tables, :func:`with_link` (the data as the receiver gets it over a V2V link) and
:func:`env_data` (the data as the env observes it). The sequence runner
(:mod:`trackenv.envs.rollout`), the envs (:mod:`trackenv.envs.functional`) and the learners use
it; :mod:`trackenv.envs.data_sources` loads it from files or a synthetic scenario."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from trackenv import geometry
from trackenv.data.v2v4real import DetectionTable, SeqMapEntry, TrackTable
from trackenv.data.v2v_link import deliver_sequences
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.features import positional_feature

__all__ = ["TrackData", "pad_detections", "with_link", "with_scores", "env_data"]

_POSE_DIM = 4
_DONTCARE = "dontcare"


@dataclass(frozen=True)
class TrackData:
    """``N`` sequences as padded tensors (``T`` frames, ``C`` CAVs, ``D`` detections, ``G`` labels):
    the one container of the sequence runner, the envs and the learners.

    | field | shape | meaning |
    |---|---|---|
    | ``boxes`` | ``(N, T, C, D, 7)`` | detections, internal order, receiver's frame (float64) |
    | ``score``, ``det_mask`` | ``(N, T, C, D)`` | scores; real detections |
    | ``row`` | ``(N, T, C, D)`` int64 | row in the CAV tables concatenated (-1: padding) |
    | ``pose`` | ``(N, T, C, 4)`` | CAV pose ``(tx, ty, tz, yaw)`` as the receiver knows it |
    | ``pose_valid`` | ``(N, T, C)`` bool | whether the pose is known |
    | ``bev`` | ``(N, T, C, D, ch, S, S)`` or None | BEV map per detection |
    | ``age`` | ``(N, T, C, D)`` int64 or None | frames since capture
    (:mod:`trackenv.data.v2v_link`) |
    | ``pos``, ``pos_valid`` | ``(N, T, C, D, 18)`` or None | positional features
    (:meth:`with_features`) |
    | ``receiver_pose`` | ``(N, T, 4)`` or None | the receiver's world pose ``(x, y, z, yaw)``
    in the box files' axes, where the data has it (synthetic) |
    | ``receiver_motion`` | ``(N, T, 5)`` float64 or None | its motion into each frame from the
    one before (:func:`trackenv.geometry.ego_motion.relative_motion`; 0 at frame 0 and after the
    end) |
    | ``gt_boxes`` | ``(N, T, G, 7)`` | ground truth, internal order (none: ``G = 1``, masked) |
    | ``gt_mask`` | ``(N, T, G)`` bool | real labels (DontCare rows left out) |
    | ``length`` | ``(N,)`` int64 | frames of each sequence |

    ``entries`` are the sequence-map entries, ``tables`` each sequence's detection tables (CAV
    order), ``cav_names`` the CAVs' names. Frame ``t`` is the sequence map's frame
    ``first + t``; frames after a sequence's end are masked out.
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
    age: torch.Tensor | None = None
    pos: torch.Tensor | None = None
    pos_valid: torch.Tensor | None = None
    receiver_pose: torch.Tensor | None = None
    receiver_motion: torch.Tensor | None = None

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
        for f in ("bev", "pos", "receiver_pose"):
            if getattr(self, f) is not None:
                fields[f] = getattr(self, f).to(dtype)
        return dataclasses.replace(self, **fields)

    def with_features(self) -> TrackData:
        """The same data with ``pos``, ``pos_valid`` ``(N, T, C, D, 18)`` computed once
        (:func:`trackenv.envs.features.positional_feature`, in the data's dtype): an env step then
        only indexes them."""
        pos, valid = positional_feature(self.boxes, self.pose.unsqueeze(-2),
                                        self.pose_valid.unsqueeze(-1))
        return dataclasses.replace(self, pos=pos.to(self.boxes.dtype), pos_valid=valid)

    def padded(self, max_detections: int) -> TrackData:
        """The same data padded to ``D = max_detections`` detections per CAV and frame; raises
        ValueError naming the first frame with more."""
        count = self.det_mask.sum(-1)  # (N, T, C)
        if int(count.max()) > max_detections:
            i, t, c = (int(v) for v in (count > max_detections).nonzero()[0])
            entry = self.entries[i]
            raise ValueError(f"sequence {entry.name} frame {entry.first + t} CAV "
                             f"{self.cav_names[c]!r}: {int(count[i, t, c])} detections, more "
                             f"than max_detections = {max_detections} (pass a larger "
                             f"max_detections)")
        extra = max_detections - self.max_detections
        if extra <= 0:
            return self
        fields = {"row": -1, "det_mask": False, "score": 0.0, "boxes": 0.0, "bev": 0.0,
                  "pos": 0.0, "pos_valid": False, "age": 0}
        return dataclasses.replace(self, **{f: _pad_dim3(getattr(self, f), extra, v)
                                            for f, v in fields.items()
                                            if getattr(self, f) is not None})


def _pad_dim3(x: torch.Tensor, extra: int, value) -> torch.Tensor:
    """``x (N, T, C, D, ...)`` with ``extra`` entries of ``value`` appended along ``D``."""
    pad = torch.full(x.shape[:3] + (extra,) + x.shape[4:], value, dtype=x.dtype)
    return torch.cat([x, pad], 3)


def _frame_slots(table: DetectionTable, first: int):
    """Frame index ``t`` and position within its frame (file order) of every row."""
    t = table.frame - first
    order = np.argsort(t, kind="stable")
    slot = np.empty(len(t), dtype=np.int64)
    if len(t):
        sorted_t = t[order]
        starts = np.r_[0, np.flatnonzero(np.diff(sorted_t)) + 1]
        run_start = np.repeat(starts, np.diff(np.r_[starts, len(t)]))
        slot[order] = np.arange(len(t)) - run_start
    return t, slot


def _pad(sequences, n_frames: int, ages=None):
    """``boxes (N, T, C, D, 7)``, ``score``, ``mask``, ``row`` and ``age`` (zeros without
    ``ages``, per sequence and CAV one array aligned with the table) of ``[(entry, tables),
    ...]``."""
    n_cav = len(sequences[0][1])
    if n_cav < 1 or any(len(tables) != n_cav for _, tables in sequences):
        raise ValueError("every sequence needs the same number (>= 1) of CAV detection tables")
    slots = [[_frame_slots(tab, entry.first) for tab in tables] for entry, tables in sequences]
    n_det = max([int(s.max()) + 1 for per_seq in slots for _, s in per_seq if len(s)] + [1])
    shape = (len(sequences), n_frames, n_cav, n_det)
    boxes = np.zeros(shape + (7,))
    boxes[..., 4:] = 1.0  # padding boxes have unit size: no 0/0 in masked-out affinities
    score, mask = np.zeros(shape), np.zeros(shape, dtype=bool)
    row = np.full(shape, -1, dtype=np.int64)
    age = np.zeros(shape, dtype=np.int64)
    for b, (_, tables) in enumerate(sequences):
        offset = 0
        for c, tab in enumerate(tables):
            t, s = slots[b][c]
            boxes[b, t, c, s] = geometry.file_to_internal(tab.box3d)
            score[b, t, c, s] = tab.score
            mask[b, t, c, s] = True
            row[b, t, c, s] = offset + np.arange(len(tab))
            if ages is not None:
                age[b, t, c, s] = ages[b][c]
            offset += len(tab)
    return boxes, score, mask, row, age


def _labels_as_detections(entries, labels) -> list:
    """Each sequence's labels (DontCare rows and negative ids left out) as one detection table."""
    rows = []
    for entry, lab in zip(entries, labels, strict=True):
        keep = (lab.track_id >= 0) & np.array([_DONTCARE not in str(t).lower() for t in lab.type],
                                               dtype=bool).reshape(-1)
        n = int(keep.sum())
        rows.append((entry, [DetectionTable(
            frame=lab.frame[keep], type=np.zeros(n, dtype=np.int64),
            box2d=lab.box2d[keep].reshape(-1, 4), score=np.zeros(n),
            box3d=lab.box3d[keep].reshape(-1, 7), alpha=lab.alpha[keep])]))
    return rows


def pad_detections(sequences: Sequence[tuple[SeqMapEntry, Sequence[DetectionTable]]], *,
                   labels: Sequence[TrackTable] | None = None, cav_names=None, pose=None,
                   pose_valid=None, ages=None) -> TrackData:
    """Pad ``[(entry, [table_cav0, table_cav1, ...]), ...]`` (same number of CAVs each) and
    optionally their ``labels`` (one table per sequence) into a :class:`TrackData`. Every frame
    ``first..last`` of the sequence map is a frame, with or without detections. Without ``pose``
    only the receiver's own pose (the identity) is known. ``ages``: per sequence and CAV the age of
    each row (:func:`trackenv.data.v2v_link.deliver`); None: every detection is fresh."""
    if not sequences:
        raise ValueError("pad_detections needs at least one sequence")
    entries = tuple(entry for entry, _ in sequences)
    length = np.array([entry.num_frames for entry in entries], dtype=np.int64)
    n, t_max = len(entries), int(length.max())
    boxes, score, mask, row, age = _pad(sequences, t_max, ages)
    n_cav = boxes.shape[2]
    if labels is None:
        gt_boxes, gt_mask = np.zeros((n, t_max, 1, 7)), np.zeros((n, t_max, 1), dtype=bool)
    else:
        gt_boxes, _, gt_mask, _, _ = _pad(_labels_as_detections(entries, labels), t_max)
        gt_boxes, gt_mask = gt_boxes[:, :, 0], gt_mask[:, :, 0]
    if pose is None:
        pose = torch.zeros(n, t_max, n_cav, _POSE_DIM, dtype=torch.float64)
        pose_valid = torch.zeros(n, t_max, n_cav, dtype=torch.bool)
        pose_valid[:, :, 0] = True  # the receiver's own pose is the identity
    names = tuple(cav_names) if cav_names is not None else tuple(str(c) for c in range(n_cav))
    return TrackData(
        entries=entries, cav_names=names, tables=tuple(tuple(t) for _, t in sequences),
        length=torch.from_numpy(length), boxes=torch.from_numpy(boxes),
        score=torch.from_numpy(score), det_mask=torch.from_numpy(mask),
        row=torch.from_numpy(row), pose=pose, pose_valid=pose_valid,
        gt_boxes=torch.from_numpy(gt_boxes), gt_mask=torch.from_numpy(gt_mask),
        age=None if ages is None else torch.from_numpy(age),
    )


def with_link(data: TrackData, links, seed: int) -> TrackData:
    """``data`` as the receiver gets it over ``links`` (one
    :class:`trackenv.data.v2v_link.LinkConfig` per CAV after the receiver;
    :func:`trackenv.data.v2v_link.deliver_sequences`): each CAV's delivered rows in the frames they
    arrive at, with their ``age``; labels, poses and BEV maps (per delivered row) kept, floats in
    ``data``'s dtype. A delayed box stays in the receiver's frame at its capture (the envs do not
    compensate ego motion)."""
    if all(link.perfect for link in links):
        return data
    sequences, ages, origin = deliver_sequences(list(zip(data.entries, data.tables, strict=True)),
                                                links, seed, with_rows=True)
    new = pad_detections(sequences, cav_names=data.cav_names, pose=data.pose,
                         pose_valid=data.pose_valid, ages=ages)
    new = dataclasses.replace(new, gt_boxes=data.gt_boxes, gt_mask=data.gt_mask,
                              receiver_pose=data.receiver_pose,
                              receiver_motion=data.receiver_motion,
                              bev=None if data.bev is None else _bev_by_row(data, new, origin))
    return new.to(data.boxes.dtype)


def _bev_by_row(old: TrackData, new: TrackData, origin: list[np.ndarray]) -> torch.Tensor:
    """The BEV maps of ``new``'s detections, looked up by the original row of each."""
    out = torch.zeros(new.det_mask.shape + old.bev.shape[4:], dtype=old.bev.dtype)
    for i, orig in enumerate(origin):
        valid = old.row[i] >= 0
        by_row = torch.zeros((int(old.row[i].max()) + 1,) + old.bev.shape[4:],
                             dtype=old.bev.dtype)
        by_row[old.row[i][valid]] = old.bev[i][valid]
        keep = new.row[i] >= 0
        out[i][keep] = by_row[torch.from_numpy(orig)[new.row[i][keep]]]
    return out


def with_scores(data: TrackData, transform) -> TrackData:
    """``data`` with its detection scores mapped by ``transform`` (a
    :class:`trackenv.tracker.score_transform.ScoreTransform`; the identity: ``data`` itself),
    float64 before any dtype change. Raises ValueError when a real detection's mapped score lies
    outside ``[0, 1]`` (the bounds of the envs' ``score`` observation), naming the range."""
    score = data.score if transform.is_identity else torch.from_numpy(
        transform(data.score.numpy()))
    real = score[data.det_mask]
    if real.numel() and not (0.0 <= float(real.min()) and float(real.max()) <= 1.0):
        raw = data.score[data.det_mask]
        raise ValueError(
            f"the envs read a detection score as a probability in [0, 1], but the data's scores"
            f" range {float(raw.min()):g}..{float(raw.max()):g}, mapped by score_transform"
            f" {transform.describe()} to {float(real.min()):g}..{float(real.max()):g}: set"
            f" EnvConfig.score_transform to sigmoid, or affine (score_scale, score_shift) onto"
            f" [0, 1]")
    return data if transform.is_identity else dataclasses.replace(data, score=score)
def env_data(data: TrackData, config: EnvConfig) -> TrackData:
    """The data as the envs use it: delivered over the config's V2V link (:func:`with_link`),
    scores mapped into ``[0, 1]`` (:func:`with_scores`, ``score_transform``), floats in the
    config's dtype, padded to ``config.max_detections`` (ValueError naming a frame with more),
    positional features precomputed (:meth:`TrackData.with_features`)."""
    if not config.link().perfect:
        data = with_link(data, (config.link(),) * (data.num_cavs - 1), config.link_seed)
    data = with_scores(data, config.score_map()).to(config.torch_dtype)
    if config.max_detections is not None:
        data = data.padded(config.max_detections)
    return data.with_features()
