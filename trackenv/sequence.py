"""Run the tracker over whole sequences: detection tables in, :class:`TrackTable` results out.

- :class:`TrackData`: the one padded-data container (detections, labels, poses of ``N``
  sequences), used by this runner, the envs (:mod:`trackenv.core`) and the learners;
  :func:`pad_detections` builds it from detection tables (``C`` CAVs each, CAV 0 the receiver);
  every frame ``first..last`` of the sequence map is a frame, with or without detections;
  sequences shorter than ``T`` are masked out after their end.
- :func:`run_batch`, the one sequence runner (the CLI, the evaluation, the envs' rollouts, the
  learners' validation): steps :func:`trackenv.tracker.step_bank` over the frames of a batch
  of sequences and returns one :class:`TrackTable` per sequence (:func:`track_table`: emitted
  tracks in reverse creation order per frame, as AB3DMOT writes them). A batch of ``B``
  sequences gives exactly the results of ``B`` runs of one sequence: environments never
  interact. Ids run on across the sequences of a run (sequence ``i`` starts after the ids the
  earlier ones used, as AB3DMOT's global counter).
- :func:`track_sequences` loads folders, runs one sequence at a time or all as one batch, and
  measures frames, time and the communication cost (:func:`communication_cost`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from trackenv import geometry, tracker
from trackenv.data.v2v4real import (
    DetectionTable,
    SeqMapEntry,
    TrackTable,
    load_detection_folders,
)
from trackenv.ego_motion import relative_motion
from trackenv.features import positional_feature
from trackenv.link import deliver_sequences

__all__ = [
    "TYPE_NAMES",
    "track_table",
    "with_link",
    "existence_rows",
    "covariance_rows",
    "TrackData",
    "TrackingRun",
    "pad_detections",
    "run_batch",
    "track_sequences",
    "communication_cost",
    "find_seqmap",
    "BYTES_PER_FLOAT",
    "BOX_FLOATS",
    "COVARIANCE_FLOATS",
]

TYPE_NAMES = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}
BYTES_PER_FLOAT = 4  # float32 on the wire
BOX_FLOATS = 7  # a detection box (late fusion)
COVARIANCE_FLOATS = 10  # DMSTrack also sends the 10 covariance values
BYTES_PER_MB = 1e6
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
    | ``age`` | ``(N, T, C, D)`` int64 or None | frames since capture (:mod:`trackenv.link`) |
    | ``pos``, ``pos_valid`` | ``(N, T, C, D, 18)`` or None | positional features
    (:meth:`with_features`) |
    | ``receiver_pose`` | ``(N, T, 4)`` or None | the receiver's world pose ``(x, y, z, yaw)``
    in the box files' axes, where the data has it (synthetic) |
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

    def receiver_motion(self) -> np.ndarray | None:
        """``(N, T, 5)``: the receiver's motion into each frame from the one before
        (:func:`trackenv.ego_motion.relative_motion`, ``v2v4real`` axes; 0 at frame 0 and after
        a sequence's end), or None without receiver poses."""
        if self.receiver_pose is None:
            return None
        motion = np.zeros(tuple(self.receiver_pose.shape[:2]) + (5,))
        for i, n in enumerate(self.length.tolist()):
            pose = self.receiver_pose[i, :n].to(torch.float64).numpy()
            motion[i, :n] = relative_motion(pose, "v2v4real")
        return motion

    def with_features(self) -> TrackData:
        """The same data with ``pos``, ``pos_valid`` ``(N, T, C, D, 18)`` computed once
        (:func:`trackenv.features.positional_feature`, in the data's dtype): an env step then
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
                             f"than max_detections = {max_detections}")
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
    ``first..last`` of the sequence map is a frame, with or without detections. Without
    ``pose`` only the receiver's own pose (the identity) is known. ``ages``: per sequence and
    CAV the age of each row (:func:`trackenv.link.deliver`); None: every detection is fresh."""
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


def find_seqmap(folder) -> Path:
    """The sequence map of a detection folder: ``FOLDER/seqmap.txt`` if present, else the labels'
    map of the same split, ``ROOT/labels/SPLIT/seqmap.txt`` for a folder
    ``ROOT/detections/DETECTOR/SPLIT[/CAV]`` (e.g. ``.../detections/pointpillars/test/ego`` ->
    ``.../labels/test/seqmap.txt``). Raises ``FileNotFoundError`` naming the places looked at."""
    folder = Path(folder)
    tried = [folder / "seqmap.txt"]
    parts = folder.resolve().parts
    if "detections" in parts:
        i = len(parts) - 1 - parts[::-1].index("detections")
        if len(parts) > i + 2:
            tried.append(Path(*parts[:i]) / "labels" / parts[i + 2] / "seqmap.txt")
    for path in tried:
        if path.is_file():
            return path
    raise FileNotFoundError(
        "no sequence map given (--seqmap) and none found at " + " or ".join(map(str, tried))
    )


if TYPE_CHECKING:
    from tensordict import TensorDict

ResidualFn = Callable[["TensorDict"], torch.Tensor]


def _frame_inputs(data: TrackData, seqs: np.ndarray, t: int) -> TensorDict:
    from tensordict import TensorDict  # only with a residual_fn: it imports torch._dynamo (~2 s)

    seq = torch.from_numpy(seqs)
    first = torch.as_tensor([data.entries[i].first for i in seqs], dtype=torch.int64)
    return TensorDict(
        {"boxes": data.boxes[seq, t], "score": data.score[seq, t], "mask": data.det_mask[seq, t],
         "row": data.row[seq, t], "frame": first + t, "seq": seq,
         "t": torch.full((len(seqs),), t, dtype=torch.int64),
         **({} if data.age is None else {"age": data.age[seq, t]})},
        batch_size=[len(seqs)],
    )


def run_batch(data: TrackData, config: tracker.TrackerConfig, *, sequences=None,
              residual_fn: ResidualFn | None = None, id_offset: int = 0,
              progress: Callable[[int], None] | None = None,
              collect: Callable[[dict, dict], np.ndarray] | None = None,
              ego: np.ndarray | None = None):
    """Track ``sequences`` of ``data`` (indices, default all) as one batch of environments
    (inference, no gradients); returns ``(tables, ids_used)`` (one :class:`TrackTable` per
    sequence, in the given order), and with ``collect`` also one array ``(N, ...)`` per table:
    ``collect(bank, out) (B, K, ...)`` after each frame (the bank after the step and its output,
    :func:`trackenv.tracker.step_bank`) at each output row's slot; e.g.
    :func:`existence_rows` (what an existence model sees) or :func:`covariance_rows`.

    ``residual_fn(frame)`` (optional) maps a TensorDict with ``boxes (B, C, D, 7)``, ``score``,
    ``mask``, ``row``, ``frame (B,)`` (the sequence map's frame), ``seq (B,)`` (indices into
    ``data``) and ``t (B,)`` to residuals ``(B, C, D, 10)``. Sequence ``b``'s ids start at
    ``config.first_id + id_offset +`` the ids of sequences ``0..b-1`` (at ``config.first_id``
    with ``config.sequence_ids``). ``progress(n)`` is called
    after each frame with the number of sequence frames it processed. ``ego (N, T, 5)``
    (optional, aligned with ``data``): the receiver's motion per frame
    (:mod:`trackenv.ego_motion`). The step runs on numpy arrays
    (:func:`trackenv.tracker.step_bank`).
    """
    seqs = np.arange(data.num_sequences) if sequences is None else np.asarray(sequences)
    fdt = np.float32 if config.dtype == "float32" else np.float64

    def frames(x, dtype=None):  # (T, B, ...) contiguous, in the tracker's dtype
        return np.ascontiguousarray(np.swapaxes(x.numpy()[seqs], 0, 1), dtype=dtype)

    boxes, score = frames(data.boxes, fdt), frames(data.score, fdt)
    mask, row = frames(data.det_mask), frames(data.row)
    age = None if data.age is None else frames(data.age)
    motion = None if ego is None else np.swapaxes(np.asarray(ego)[seqs], 0, 1)  # (T, B, 5)
    num_frames = data.length.numpy()[seqs]
    bank = tracker.init_bank(len(seqs), config)
    chunks = []
    with torch.no_grad():
        for t in range(int(num_frames.max())):
            residuals = None
            if residual_fn is not None:
                residuals = residual_fn(_frame_inputs(data, seqs, t)).detach().cpu().numpy()
                residuals = residuals.astype(fdt)
            bank, out = tracker.step_bank(bank, boxes[t], score[t], mask[t], config,
                                          residuals=residuals, extra={"row": row[t]},
                                          ego=None if motion is None else motion[t],
                                          age=None if age is None else age[t])
            env, slot = np.nonzero(out["emit"] & (t < num_frames)[:, None])
            if len(env):
                phi = (collect(bank, out)[env, slot] if collect is not None
                       else np.zeros((len(env), 0)))
                chunks.append((np.full(len(env), t), env, out["box"][env, slot],
                               out["track_id"][env, slot], out["order"][env, slot],
                               out["score"][env, slot], out["extra"]["row"][env, slot], phi))
            if progress is not None:
                progress(int((t < num_frames).sum()))
    created = bank["next_id"] - config.first_id
    offsets = id_offset + np.concatenate([[0], np.cumsum(created)[:-1]])
    if config.sequence_ids:
        offsets = np.zeros_like(offsets)
    tables, phis = _tables(data, seqs, chunks, offsets)
    if collect is not None:
        return tables, int(created.sum()), phis
    return tables, int(created.sum())


def existence_rows(bank: dict, out: dict) -> np.ndarray:
    """``collect`` of :func:`run_batch`: :func:`trackenv.tracker.existence_features` ``(B, K,
    F)`` of the tracks alive in the frame."""
    return tracker.existence_features(bank, out["alive"])


def covariance_rows(bank: dict, out: dict) -> np.ndarray:
    """``collect`` of :func:`run_batch`: the ground-plane ``(x, z)`` block ``(B, K, 2, 2)`` of
    each track's covariance (posterior if updated in the frame, prior if coasting)."""
    xz = [0, 2]
    return tracker.covariance(bank)[:, :, xz][:, :, :, xz]


def _tables(data: TrackData, seqs, chunks, offsets):
    """One :class:`TrackTable` (and feature array) per environment from the emitted rows:
    frame by frame, reverse creation order within a frame, as AB3DMOT writes them."""
    if chunks:
        t, env, box, tid, order, score, row, phi = (np.concatenate(v)
                                                    for v in zip(*chunks, strict=True))
    else:
        t = env = tid = order = row = np.zeros(0, dtype=np.int64)
        box, score, phi = np.zeros((0, 7)), np.zeros(0), np.zeros(0)
    tables, phis = [], []
    for b, seq in enumerate(seqs):
        sel = np.flatnonzero(env == b)
        sel = sel[np.lexsort((-order[sel], t[sel]))]
        tables.append(track_table(data, int(seq), t[sel], box[sel], tid[sel] + offsets[b],
                                  score[sel], row[sel]))
        phis.append(phi[sel])
    return tables, phis


def track_table(data: TrackData, seq: int, t, box, track_id, score, row) -> TrackTable:
    """The result table of sequence ``seq``: rows at frame indices ``t (N,)`` with boxes ``box
    (N, 7)`` (internal order), ids, scores and the data row of each track's last matched
    detection (its type, alpha and 2D box are written)."""
    cat = data.tables[seq]
    types = np.concatenate([tab.type for tab in cat])
    alpha = np.concatenate([tab.alpha for tab in cat])
    box2d = np.concatenate([tab.box2d for tab in cat]).reshape(-1, 4)
    n = len(t)
    return TrackTable(
        frame=(data.entries[seq].first + t).astype(np.int64),
        track_id=np.asarray(track_id, dtype=np.int64),
        type=np.array([TYPE_NAMES.get(int(v), str(int(v))) for v in types[row]], dtype=object),
        truncation=np.zeros(n),
        occlusion=np.zeros(n),
        alpha=alpha[row].astype(np.float64),
        box2d=box2d[row].astype(np.float64),
        box3d=geometry.internal_to_file(np.asarray(box, dtype=np.float64).reshape(-1, 7)),
        score=np.asarray(score, dtype=np.float64),
    )


def communication_cost(tables_by_seq: Sequence[Sequence[DetectionTable]], num_frames: int, *,
                       with_covariance: bool = False) -> float:
    """Mean MB (10^6 bytes) per frame sent by the CAVs other than the receiver (CAV 0):
    7 float32 per detection, 17 with DMSTrack's covariance."""
    floats = BOX_FLOATS + (COVARIANCE_FLOATS if with_covariance else 0)
    sent = sum(len(tab) for tables in tables_by_seq for tab in tables[1:])
    return sent * floats * BYTES_PER_FLOAT / max(num_frames, 1) / BYTES_PER_MB


@dataclass(frozen=True)
class TrackingRun:
    """Result of :func:`track_sequences`: ``tables`` per sequence name, ``frames`` processed,
    ``seconds`` of tracking (data loaded and padded beforehand), ``load_seconds``, and the
    communication cost in MB per frame (boxes only / boxes with covariance)."""

    tables: dict[str, TrackTable]
    frames: int
    seconds: float
    load_seconds: float
    comm_mb: float
    comm_mb_covariance: float
    ids_used: int = 0  # tracks created (ids consumed), shown or not

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def track_sequences(folders: Sequence, seqmap: Sequence[SeqMapEntry],
                    config: tracker.TrackerConfig, *, batch: bool = True,
                    num_envs: int | None = None, residual_fn: ResidualFn | None = None,
                    progress: Callable[[int], None] | None = None,
                    types: Sequence[int] | None = None,
                    ego: dict[str, np.ndarray] | None = None, links=None,
                    link_seed: int = 0) -> TrackingRun:
    """Track every sequence of ``seqmap`` from the detection ``folders`` (one per CAV, the
    receiver first): all sequences as one batch (``batch=True``), one at a time, or (``num_envs``
    given, overriding ``batch``) ``num_envs`` sequences at a time, each batch one call of
    :func:`run_batch` with ``num_envs`` environments. The results do not depend on the grouping.
    ``types``: keep only detections of these types; ``ego``: ``{name: (T, 5)}`` receiver motion
    per frame of each sequence (:mod:`trackenv.ego_motion`); ``links``: one
    :class:`trackenv.link.LinkConfig` per CAV after the receiver (None: perfect links), drawn
    with ``link_seed``; the communication cost counts what was delivered."""
    if num_envs is not None and (isinstance(num_envs, bool) or not isinstance(num_envs, int)
                                 or num_envs < 1):
        raise ValueError(f"num_envs must be an integer >= 1 ({num_envs!r})")
    start = time.perf_counter()
    loaded = load_detection_folders(list(folders), list(seqmap))
    if types is not None:
        loaded = {k: [t.select(np.isin(t.type, types)) for t in v] for k, v in loaded.items()}
    sequences = [(entry, loaded[entry.name]) for entry in seqmap]
    ages = None
    if links is not None and not all(link.perfect for link in links):
        sequences, ages = deliver_sequences(
            sequences, links, link_seed,
            motions=None if ego is None else [ego[e.name] for e in seqmap])
    data = pad_detections(sequences, ages=ages)
    motion = None
    if ego is not None:  # (N, T, 5), zero after a sequence's end
        t_max = data.det_mask.shape[1]
        motion = np.stack([np.pad(ego[e.name], ((0, t_max - e.num_frames), (0, 0)))
                           for e in seqmap])
    size = num_envs if num_envs is not None else (len(sequences) if batch else 1)
    load_seconds = time.perf_counter() - start
    start = time.perf_counter()
    tables: dict[str, TrackTable] = {}
    ids_used = 0
    for lo in range(0, len(sequences), size):
        group = np.arange(lo, min(lo + size, len(sequences)))
        results, used = run_batch(data, config, sequences=group, residual_fn=residual_fn,
                                  id_offset=ids_used, progress=progress, ego=motion)
        ids_used += used
        tables.update({data.entries[i].name: tab for i, tab in zip(group, results,
                                                                     strict=True)})
    seconds = time.perf_counter() - start
    frames = sum(entry.num_frames for entry in seqmap)
    per_seq = [tables_ for _, tables_ in sequences]
    return TrackingRun(
        tables=tables, frames=frames, seconds=seconds, load_seconds=load_seconds,
        comm_mb=communication_cost(per_seq, frames),
        comm_mb_covariance=communication_cost(per_seq, frames, with_covariance=True),
        ids_used=ids_used,
    )


def with_link(data: TrackData, links, seed: int) -> TrackData:
    """``data`` as the receiver gets it over ``links`` (one :class:`trackenv.link.LinkConfig`
    per CAV after the receiver; :func:`trackenv.link.deliver_sequences`): each CAV's delivered rows
    in the frames they arrive at, with their ``age``; labels, poses and BEV maps (per delivered
    row) kept, floats in ``data``'s dtype. A delayed box stays in the receiver's frame at its
    capture (the envs do not compensate ego motion)."""
    if all(link.perfect for link in links):
        return data
    sequences, ages, origin = deliver_sequences(list(zip(data.entries, data.tables, strict=True)),
                                                links, seed, with_rows=True)
    new = pad_detections(sequences, cav_names=data.cav_names, pose=data.pose,
                         pose_valid=data.pose_valid, ages=ages)
    new = dataclasses.replace(new, gt_boxes=data.gt_boxes, gt_mask=data.gt_mask,
                              receiver_pose=data.receiver_pose,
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
