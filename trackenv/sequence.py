"""Run the tracker over whole sequences: detection tables in, :class:`TrackTable` results out.

- :func:`pad_detections` turns the detection tables of ``B`` sequences (``C`` CAVs each, CAV 0
  the receiver) into padded frame tensors ``(T, B, C, D, ...)`` with masks; every frame
  ``first..last`` of the sequence map is a frame, with or without detections; sequences shorter
  than ``T`` are masked out after their end.
- :func:`run_batch` steps :func:`trackenv.tracker.step` over the frames of such a batch and
  returns one :class:`TrackTable` per sequence (emitted tracks in reverse creation order per
  frame, as AB3DMOT writes them). A batch of ``B`` sequences gives exactly the results of ``B``
  runs of one sequence: environments never interact. Ids run on across the sequences of a run
  (sequence ``i`` starts after the ids the earlier ones used, as AB3DMOT's global counter).
- :func:`track_sequences` loads folders, runs one sequence at a time or all as one batch, and
  measures frames, time and the communication cost (:func:`communication_cost`).
"""

from __future__ import annotations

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

__all__ = [
    "TYPE_NAMES",
    "DetectionBatch",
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


@dataclass(frozen=True)
class DetectionBatch:
    """Detections of ``B`` sequences as padded frame tensors.

    ``boxes (T, B, C, D, 7)`` internal order ``(x, y, z, ry, l, w, h)`` float64, ``score (T, B,
    C, D)``, ``mask (T, B, C, D)`` bool, ``row (T, B, C, D)`` int64: the detection's row in its
    sequence's CAV tables concatenated in CAV order (-1 for padding). ``entries (B,)`` the
    sequence map entries, ``num_frames (B,)``, ``tables`` the source tables per sequence.
    """

    entries: tuple[SeqMapEntry, ...]
    num_frames: np.ndarray
    boxes: torch.Tensor
    score: torch.Tensor
    mask: torch.Tensor
    row: torch.Tensor
    tables: tuple[tuple[DetectionTable, ...], ...]

    @property
    def batch_size(self) -> int:
        return len(self.entries)

    @property
    def num_cavs(self) -> int:
        return self.mask.shape[2]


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


def pad_detections(sequences: Sequence[tuple[SeqMapEntry, Sequence[DetectionTable]]]
                   ) -> DetectionBatch:
    """Pad ``[(entry, [table_cav0, table_cav1, ...]), ...]`` (same number of CAVs each)."""
    if not sequences:
        raise ValueError("pad_detections needs at least one sequence")
    n_cav = len(sequences[0][1])
    if n_cav < 1 or any(len(tables) != n_cav for _, tables in sequences):
        raise ValueError("every sequence needs the same number (>= 1) of CAV detection tables")
    slots = [[_frame_slots(tab, entry.first) for tab in tables] for entry, tables in sequences]
    num_frames = np.array([entry.num_frames for entry, _ in sequences], dtype=np.int64)
    n_frames = int(num_frames.max())
    n_det = max([int(s.max()) + 1 for per_seq in slots for _, s in per_seq if len(s)] + [1])
    shape = (n_frames, len(sequences), n_cav, n_det)
    boxes = np.zeros(shape + (7,))
    boxes[..., 4:] = 1.0  # padding boxes have unit size: no 0/0 in masked-out affinities
    score = np.zeros(shape)
    mask = np.zeros(shape, dtype=bool)
    row = np.full(shape, -1, dtype=np.int64)
    for b, (_, tables) in enumerate(sequences):
        offset = 0
        for c, tab in enumerate(tables):
            t, s = slots[b][c]
            boxes[t, b, c, s] = geometry.file_to_internal(tab.box3d)
            score[t, b, c, s] = tab.score
            mask[t, b, c, s] = True
            row[t, b, c, s] = offset + np.arange(len(tab))
            offset += len(tab)
    return DetectionBatch(
        entries=tuple(entry for entry, _ in sequences),
        num_frames=num_frames,
        boxes=torch.from_numpy(boxes),
        score=torch.from_numpy(score),
        mask=torch.from_numpy(mask),
        row=torch.from_numpy(row),
        tables=tuple(tuple(tables) for _, tables in sequences),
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


def _frame_inputs(batch: DetectionBatch, t: int) -> TensorDict:
    from tensordict import TensorDict  # only with a policy: it imports torch._dynamo (~2 s)

    frame = torch.as_tensor([e.first + t for e in batch.entries], dtype=torch.int64)
    return TensorDict(
        {"boxes": batch.boxes[t], "score": batch.score[t], "mask": batch.mask[t],
         "row": batch.row[t], "frame": frame},
        batch_size=[batch.batch_size],
    )


def run_batch(batch: DetectionBatch, config: tracker.TrackerConfig, *,
              residual_fn: ResidualFn | None = None, id_offset: int = 0,
              progress: Callable[[int], None] | None = None, features: bool = False):
    """Track every sequence of ``batch`` (inference, no gradients); returns
    ``(tables, ids_used)``, and with ``features=True`` also one array ``(N, F)`` per table: the
    :func:`trackenv.tracker.existence_features` of each output row (what an existence model
    sees).

    ``residual_fn(frame)`` (optional) maps a TensorDict with ``boxes (B, C, D, 7)``, ``score``,
    ``mask``, ``row`` and ``frame (B,)`` to residuals ``(B, C, D, 10)``. Sequence ``b``'s ids
    start at ``config.first_id + id_offset +`` the ids of sequences ``0..b-1`` (at
    ``config.first_id`` with ``config.sequence_ids``). ``progress(n)``
    is called after each frame with the number of sequence frames it processed. The step runs
    on numpy arrays (:func:`trackenv.tracker.step` without gradients does the same).
    """
    n_env = batch.batch_size
    xp = tracker._NumpyBackend
    fdt = xp.float_dtype(config)
    s = tracker._initial_arrays(n_env, config, config.capacity, xp)
    boxes = batch.boxes.numpy().astype(fdt)
    score = batch.score.numpy().astype(fdt)
    mask = batch.mask.numpy()
    row = batch.row.numpy()
    num_frames = batch.num_frames
    chunks = []
    with torch.no_grad():
        for t in range(boxes.shape[0]):
            residuals = None
            if residual_fn is not None:
                residuals = residual_fn(_frame_inputs(batch, t)).detach().cpu().numpy()
                residuals = residuals.astype(fdt)
            s, out = tracker._step_arrays(s, boxes[t], score[t], mask[t], config, xp,
                                          residuals=residuals, extra={"row": row[t]})
            emit = out["emit"] & (t < num_frames)[:, None]
            env, slot = np.nonzero(emit)
            if len(env):
                phi = (tracker.existence_features(s["fl"], s["it"], out["alive"])[env, slot]
                       if features else np.zeros((len(env), 0)))
                chunks.append((
                    np.full(len(env), t), env, out["box"][env, slot], out["track_id"][env, slot],
                    out["order"][env, slot], out["score"][env, slot],
                    out["extra"]["row"][env, slot], phi,
                ))
            if progress is not None:
                progress(int((t < num_frames).sum()))
    created = s["next_id"] - config.first_id
    offsets = id_offset + np.concatenate([[0], np.cumsum(created)[:-1]])
    if config.sequence_ids:
        offsets = np.zeros_like(offsets)
    if chunks:
        t, env, box, tid, order, score, row, phi = (np.concatenate(v)
                                                    for v in zip(*chunks, strict=True))
    else:
        t = env = tid = order = row = np.zeros(0, dtype=np.int64)
        box, score = np.zeros((0, 7)), np.zeros(0)
        phi = np.zeros((0, len(tracker.EXISTENCE_FEATURES) if features else 0))
    tables, phis = [], []
    for b in range(n_env):
        sel = np.flatnonzero(env == b)
        sel = sel[np.lexsort((-order[sel], t[sel]))]
        tables.append(_track_table(batch, b, t[sel], box[sel], tid[sel] + offsets[b],
                                   score[sel], row[sel]))
        phis.append(phi[sel])
    if features:
        return tables, int(created.sum()), phis
    return tables, int(created.sum())


def _track_table(batch: DetectionBatch, b: int, t, box, track_id, score, row) -> TrackTable:
    cat = batch.tables[b]
    types = np.concatenate([tab.type for tab in cat])
    alpha = np.concatenate([tab.alpha for tab in cat])
    box2d = np.concatenate([tab.box2d for tab in cat]).reshape(-1, 4)
    n = len(t)
    return TrackTable(
        frame=(batch.entries[b].first + t).astype(np.int64),
        track_id=np.asarray(track_id, dtype=np.int64),
        type=np.array([TYPE_NAMES.get(int(v), str(int(v))) for v in types[row]], dtype=object),
        truncation=np.zeros(n),
        occlusion=np.zeros(n),
        alpha=alpha[row].astype(np.float64),
        box2d=box2d[row].astype(np.float64),
        box3d=geometry.internal_to_file(np.asarray(box, dtype=np.float64)),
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

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def track_sequences(folders: Sequence, seqmap: Sequence[SeqMapEntry],
                    config: tracker.TrackerConfig, *, batch: bool = True,
                    num_envs: int | None = None, residual_fn: ResidualFn | None = None,
                    progress: Callable[[int], None] | None = None) -> TrackingRun:
    """Track every sequence of ``seqmap`` from the detection ``folders`` (one per CAV, the
    receiver first): all sequences as one batch (``batch=True``), one at a time, or (``num_envs``
    given, overriding ``batch``) ``num_envs`` sequences at a time, each batch one call of
    :func:`run_batch` with ``num_envs`` environments. The results do not depend on the grouping."""
    if num_envs is not None and (isinstance(num_envs, bool) or not isinstance(num_envs, int)
                                 or num_envs < 1):
        raise ValueError(f"num_envs must be an integer >= 1 ({num_envs!r})")
    start = time.perf_counter()
    loaded = load_detection_folders(list(folders), list(seqmap))
    sequences = [(entry, loaded[entry.name]) for entry in seqmap]
    size = num_envs if num_envs is not None else (len(sequences) if batch else 1)
    groups = [sequences[i:i + size] for i in range(0, len(sequences), size)]
    padded = [pad_detections(g) for g in groups]
    load_seconds = time.perf_counter() - start
    start = time.perf_counter()
    tables: dict[str, TrackTable] = {}
    ids_used = 0
    for group in padded:
        results, used = run_batch(group, config, residual_fn=residual_fn, id_offset=ids_used,
                                  progress=progress)
        ids_used += used
        tables.update({e.name: tab for e, tab in zip(group.entries, results, strict=True)})
    seconds = time.perf_counter() - start
    frames = sum(entry.num_frames for entry in seqmap)
    per_seq = [tables_ for _, tables_ in sequences]
    return TrackingRun(
        tables=tables, frames=frames, seconds=seconds, load_seconds=load_seconds,
        comm_mb=communication_cost(per_seq, frames),
        comm_mb_covariance=communication_cost(per_seq, frames, with_covariance=True),
    )
