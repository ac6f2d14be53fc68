"""Run the tracker over whole sequences: detection tables in, :class:`TrackTable` results out.

Over the one padded-data container (:class:`trackenv.envs.track_data.TrackData`):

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

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from trackenv import geometry, tracker
from trackenv.data.v2v4real import (
    DETECTION_TYPES,
    DetectionTable,
    SeqMapEntry,
    TrackTable,
    load_detection_folders,
)
from trackenv.data.v2v_link import deliver_sequences
from trackenv.envs.track_data import TrackData, pad_detections

__all__ = [
    "TYPE_NAMES",
    "track_table",
    "existence_rows",
    "covariance_rows",
    "TrackingRun",
    "run_batch",
    "track_sequences",
    "communication_cost",
    "find_seqmap",
    "BYTES_PER_FLOAT",
    "BOX_FLOATS",
    "COVARIANCE_FLOATS",
]

TYPE_NAMES = DETECTION_TYPES  # the default class table (KITTI's; data.v2v4real.TYPE_NAMES)
BYTES_PER_FLOAT = 4  # float32 on the wire
BOX_FLOATS = 7  # a detection box (late fusion)
COVARIANCE_FLOATS = 10  # DMSTrack also sends the 10 covariance values
BYTES_PER_MB = 1e6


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
ActionFn = Callable[["TensorDict", dict], tuple]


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
              ego: np.ndarray | None = None, action_fn: ActionFn | None = None,
              type_names=TYPE_NAMES):
    """Track ``sequences`` of ``data`` (indices, default all) as one batch of environments
    (inference, no gradients); returns ``(tables, ids_used)`` (one :class:`TrackTable` per
    sequence, in the given order), and with ``collect`` also one array ``(N, ...)`` per table:
    ``collect(bank, out) (B, K, ...)`` after each frame (the bank after the step and its output,
    :func:`trackenv.tracker.step_bank`) at each output row's slot; e.g.
    :func:`existence_rows` (what an existence model sees) or :func:`covariance_rows`.

    ``residual_fn(frame)`` (optional) maps a TensorDict with ``boxes (B, C, D, 7)``, ``score``,
    ``mask``, ``row``, ``frame (B,)`` (the sequence map's frame), ``seq (B,)`` (indices into
    ``data``) and ``t (B,)`` to residuals ``(B, C, D, 10)``; ``action_fn(frame, bank)`` (or)
    also sees the bank before the frame and returns ``(residuals or None, track_action or
    None)`` (life-cycle decisions, :func:`trackenv.tracker.step_bank`; e.g.
    :func:`trackenv.envs.functional.policy_action_fn`).
    Sequence ``b``'s ids start at ``config.first_id + id_offset +`` the ids of sequences
    ``0..b-1`` (at ``config.first_id`` with ``config.sequence_ids``). ``progress(n)`` is called
    after each frame with the number of sequence frames it processed. ``ego (N, T, 5)``
    (optional, aligned with ``data``): the receiver's motion per frame
    (:mod:`trackenv.geometry.ego_motion`). The step runs on numpy arrays
    (:func:`trackenv.tracker.step_bank`). ``type_names``: the class table the tables' ``type``
    is written with (``{id: name}``; an id outside it is written as its number).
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
    chunks, act = [], _action_fn(residual_fn, action_fn)
    with torch.no_grad():
        for t in range(int(num_frames.max())):
            residuals, track_action = _frame_actions(data, seqs, t, bank, act, fdt)
            bank, out = tracker.step_bank(bank, boxes[t], score[t], mask[t], config,
                                          residuals=residuals, extra={"row": row[t]},
                                          ego=None if motion is None else motion[t],
                                          age=None if age is None else age[t],
                                          track_action=track_action)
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
    tables, phis = _tables(data, seqs, chunks, offsets, type_names)
    if collect is not None:
        return tables, int(created.sum()), phis
    return tables, int(created.sum())


def _action_fn(residual_fn: ResidualFn | None, action_fn: ActionFn | None) -> ActionFn | None:
    """The one ``action_fn(frame, bank)`` of :func:`run_batch`'s two options (None: none)."""
    if residual_fn is not None and action_fn is not None:
        raise ValueError("run_batch takes residual_fn or action_fn, not both")
    if residual_fn is not None:
        return lambda frame, bank: (residual_fn(frame), None)
    return action_fn


def _frame_actions(data: TrackData, seqs, t: int, bank: dict, act: ActionFn | None, fdt):
    """``(residuals (B, C, D, 10) or None, track_action or None)`` of frame ``t``."""
    if act is None:
        return None, None
    residuals, track_action = act(_frame_inputs(data, seqs, t), bank)
    if residuals is not None:
        residuals = residuals.detach().cpu().numpy().astype(fdt)
    return residuals, track_action


def existence_rows(bank: dict, out: dict, config: tracker.TrackerConfig | None = None
                   ) -> np.ndarray:
    """``collect`` of :func:`run_batch`: :func:`trackenv.tracker.existence_features` ``(B, K,
    F)`` of the tracks alive in the frame (the confidence through ``config``'s
    ``existence_score_map``, e.g. ``functools.partial(existence_rows, config=cfg)``; None: as
    it is)."""
    score_map = None if config is None else config.existence_score_map()
    return tracker.existence_features(bank, out["alive"], score_map)


def covariance_rows(bank: dict, out: dict) -> np.ndarray:
    """``collect`` of :func:`run_batch`: the ground-plane ``(x, z)`` block ``(B, K, 2, 2)`` of
    each track's covariance (posterior if updated in the frame, prior if coasting)."""
    xz = [0, 2]
    return tracker.covariance(bank)[:, :, xz][:, :, :, xz]


def _tables(data: TrackData, seqs, chunks, offsets, type_names):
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
                                  score[sel], row[sel], type_names))
        phis.append(phi[sel])
    return tables, phis


def track_table(data: TrackData, seq: int, t, box, track_id, score, row,
                type_names=TYPE_NAMES) -> TrackTable:
    """The result table of sequence ``seq``: rows at frame indices ``t (N,)`` with boxes ``box
    (N, 7)`` (internal order), ids, scores and the data row of each track's last matched
    detection (its type, named by ``type_names``, alpha and 2D box are written)."""
    cat = data.tables[seq]
    types = np.concatenate([tab.type for tab in cat])
    alpha = np.concatenate([tab.alpha for tab in cat])
    box2d = np.concatenate([tab.box2d for tab in cat]).reshape(-1, 4)
    n = len(t)
    return TrackTable(
        frame=(data.entries[seq].first + t).astype(np.int64),
        track_id=np.asarray(track_id, dtype=np.int64),
        type=np.array([type_names.get(int(v), str(int(v))) for v in types[row]], dtype=object),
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
                    link_seed: int = 0, make_residual_fn: Callable | None = None,
                    make_action_fn: Callable | None = None,
                    type_names=TYPE_NAMES) -> TrackingRun:
    """Track every sequence of ``seqmap`` from the detection ``folders`` (one per CAV, the
    receiver first): all sequences as one batch (``batch=True``), one at a time, or (``num_envs``
    given, overriding ``batch``) ``num_envs`` sequences at a time, each batch one call of
    :func:`run_batch` with ``num_envs`` environments. The results do not depend on the grouping.
    ``types``: keep only detections of these types; ``ego``: ``{name: (T, 5)}`` receiver motion
    per frame of each sequence (:mod:`trackenv.geometry.ego_motion`); ``links``: one
    :class:`trackenv.data.v2v_link.LinkConfig` per CAV after the receiver (None: perfect links),
    drawn with ``link_seed``; the communication cost counts what was delivered. ``make_residual_fn``
    / ``make_action_fn(data)``: :func:`run_batch`'s ``residual_fn`` / ``action_fn`` made from
    the padded (and delivered) data (:func:`trackenv.policy.actors.residual_factory`; a life-cycle
    policy: ``lambda data: core.policy_action_fn(core.env_data(data, cfg), policy, cfg)``).
    ``type_names``: the class table (``{id: name}``, :data:`trackenv.data.v2v4real.TYPE_NAMES`):
    the type ids accepted and the names written."""
    if num_envs is not None and (isinstance(num_envs, bool) or not isinstance(num_envs, int)
                                 or num_envs < 1):
        raise ValueError(f"num_envs must be an integer >= 1 ({num_envs!r})")
    start = time.perf_counter()
    loaded = load_detection_folders(list(folders), list(seqmap), type_names)
    if types is not None:
        loaded = {k: [t.select(np.isin(t.type, types)) for t in v] for k, v in loaded.items()}
    sequences = [(entry, loaded[entry.name]) for entry in seqmap]
    ages = None
    if links is not None and not all(link.perfect for link in links):
        sequences, ages = deliver_sequences(
            sequences, links, link_seed,
            motions=None if ego is None else [ego[e.name] for e in seqmap])
    data = pad_detections(sequences, ages=ages)
    if make_residual_fn is not None:
        residual_fn = make_residual_fn(data)
    action_fn = make_action_fn(data) if make_action_fn else None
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
                                  id_offset=ids_used, progress=progress, ego=motion,
                                  action_fn=action_fn, type_names=type_names)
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
