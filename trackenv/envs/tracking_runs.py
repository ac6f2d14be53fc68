"""Tracking runs from detection folders (``trackenv track`` and its Ray workers): the sequence
map of a folder (:func:`find_seqmap`), the run itself (:func:`track_sequences`: load, deliver
over the V2V link, pad, then :func:`trackenv.envs.rollout.run_batch` in groups of sequences),
what it measured (:class:`TrackingRun`: frames, time) and what the CAVs sent
(:func:`communication_cost`)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from trackenv import tracker
from trackenv.data.v2v4real import (
    DetectionTable,
    SeqMapEntry,
    TrackTable,
    load_detection_folders,
)
from trackenv.data.v2v_link import deliver_sequences
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.rollout import Policy, ResidualFn, run_batch
from trackenv.envs.track_data import TrackData, env_data, pad_detections
from trackenv.envs.track_tables import TYPE_NAMES

__all__ = ["TrackingRun", "track_sequences", "runner_data", "communication_cost",
           "find_seqmap"]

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


def runner_data(data: TrackData, config: EnvConfig, *, observed: bool) -> TrackData:
    """Padded detections as :func:`trackenv.envs.rollout.run_batch` tracks them: floats in the
    tracker's dtype (once, not per frame), and where a policy ``observed`` them, as the env
    observes them (:func:`trackenv.envs.track_data.env_data`: positional features; the config's
    link is perfect here, the data already delivered)."""
    return env_data(data, config) if observed else data.to(config.torch_dtype)


def _check_num_envs(num_envs) -> None:
    if num_envs is not None and (isinstance(num_envs, bool) or not isinstance(num_envs, int)
                                 or num_envs < 1):
        raise ValueError(f"num_envs must be an integer >= 1 ({num_envs!r})")


def track_sequences(folders: Sequence, seqmap: Sequence[SeqMapEntry],
                    config: tracker.TrackerConfig | EnvConfig, *, batch: bool = True,
                    num_envs: int | None = None, policy: Policy | None = None,
                    residual_fn: ResidualFn | None = None,
                    progress: Callable[[int], None] | None = None,
                    types: Sequence[int] | None = None,
                    ego: dict[str, np.ndarray] | None = None, links=None,
                    link_seed: int = 0, type_names=TYPE_NAMES) -> TrackingRun:
    """Track every sequence of ``seqmap`` from the detection ``folders`` (one per CAV, the
    receiver first): all sequences as one batch (``batch=True``), one at a time, or (``num_envs``
    given, overriding ``batch``) ``num_envs`` sequences at a time, each batch one call of
    :func:`trackenv.envs.rollout.run_batch` with ``num_envs`` environments. The results do not
    depend on the grouping. ``config``: a tracker configuration, or an :class:`EnvConfig` (with a
    ``policy``: its action scale and life-cycle actions; its own link unused). ``policy`` /
    ``residual_fn``: :func:`~trackenv.envs.rollout.run_batch`'s. ``types``: keep only detections
    of these types; ``ego``: ``{name: (T, 5)}`` receiver motion per frame of each sequence
    (:mod:`trackenv.geometry.ego_motion`); ``links``: one
    :class:`trackenv.data.v2v_link.LinkConfig` per CAV after the receiver (None: perfect links),
    drawn with ``link_seed``; the communication cost counts what was delivered.
    ``type_names``: the class table (``{id: name}``, :data:`trackenv.data.v2v4real.TYPE_NAMES`):
    the type ids accepted and the names written."""
    _check_num_envs(num_envs)
    env = config if isinstance(config, EnvConfig) else EnvConfig(tracker=config)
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
    if ego is not None:  # (N, T, 5), zero after a sequence's end
        t_max = data.det_mask.shape[1]
        motion = np.stack([np.pad(ego[e.name], ((0, t_max - e.num_frames), (0, 0)))
                           for e in seqmap])
        data = dataclasses.replace(data, receiver_motion=torch.from_numpy(motion))
        env = dataclasses.replace(env, ego_motion=True)
    data = runner_data(data, env, observed=policy is not None)
    size = num_envs if num_envs is not None else (len(sequences) if batch else 1)
    load_seconds = time.perf_counter() - start
    start = time.perf_counter()
    tables: dict[str, TrackTable] = {}
    ids_used = 0
    for lo in range(0, len(sequences), size):
        group = np.arange(lo, min(lo + size, len(sequences)))
        results, used = run_batch(data, env, sequences=group, policy=policy,
                                  residual_fn=residual_fn, id_offset=ids_used, progress=progress,
                                  type_names=type_names)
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
