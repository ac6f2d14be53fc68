"""The result tables of a whole-sequence run: the rows each frame emits
(:func:`emitted_rows`, with what a ``collect`` hook reads of the bank) and one
:class:`~trackenv.data.v2v4real.TrackTable` per sequence built from them
(:func:`sequence_tables`): frame by frame, reverse creation order within a frame, as AB3DMOT
writes them; the type, alpha and 2D box of each row are those of the track's last matched
detection."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from trackenv import geometry
from trackenv.data.v2v4real import DETECTION_TYPES, TrackTable
from trackenv.envs.track_data import TrackData
from trackenv.tracker import TrackBank

__all__ = ["TYPE_NAMES", "emitted_rows", "id_offsets", "sequence_tables", "track_table"]

TYPE_NAMES = DETECTION_TYPES  # the default class table (KITTI's; data.v2v4real.TYPE_NAMES)


def emitted_rows(t: int, out: dict, bank: TrackBank,
                 collect: Callable[[TrackBank, dict], np.ndarray] | None = None
                 ) -> tuple | None:
    """The rows frame ``t`` emitted (``out["emit"] (B, K)``; None if none): frame, environment,
    box, id, creation order, score, data row and ``collect(bank, out) (B, K, ...)`` (the bank
    after the step) at each row's slot (an empty column without ``collect``)."""
    env, slot = np.nonzero(out["emit"])
    if not len(env):
        return None
    phi = collect(bank, out)[env, slot] if collect is not None else np.zeros((len(env), 0))
    return (np.full(len(env), t), env, out["box"][env, slot], out["track_id"][env, slot],
            out["order"][env, slot], out["score"][env, slot], out["extra"]["row"][env, slot],
            phi)


def id_offsets(bank: TrackBank, config, id_offset: int = 0) -> tuple[np.ndarray, int]:
    """``(offsets (B,), created)``: the shift of each environment's ids after a run of whole
    sequences (environment ``b``'s start after the ids ``0..b-1`` created, from ``id_offset``;
    0 with ``config.sequence_ids``) and the ids the run created, from the final ``bank``."""
    created = bank.next_id - config.first_id
    offsets = id_offset + np.concatenate([[0], np.cumsum(created)[:-1]])
    if config.sequence_ids:
        offsets = np.zeros_like(offsets)
    return offsets, int(created.sum())


def sequence_tables(data: TrackData, seqs, chunks: list[tuple], offsets, type_names=TYPE_NAMES
                    ) -> tuple[list[TrackTable], list[np.ndarray]]:
    """One :class:`TrackTable` and one collected array per environment ``b`` (sequence
    ``seqs[b]``) from the ``chunks`` of :func:`emitted_rows`, ids shifted by ``offsets[b]``:
    frame by frame, reverse creation order within a frame; types named by ``type_names``."""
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
    detection (its type, named by ``type_names`` (``{id: name}``; an id outside it is written as
    its number), alpha and 2D box are written)."""
    cat = data.tables[seq]
    types = np.concatenate([tab.type for tab in cat])
    alpha = np.concatenate([tab.alpha for tab in cat])
    box2d = np.concatenate([tab.box2d for tab in cat]).reshape(-1, 4)
    n = len(t)
    codes, at_row = np.unique(types[row], return_inverse=True)  # each class named once
    names = np.array([type_names.get(int(v), str(int(v))) for v in codes], dtype=object)
    return TrackTable(
        frame=(data.entries[seq].first + t).astype(np.int64),
        track_id=np.asarray(track_id, dtype=np.int64),
        type=names[at_row.reshape(-1)],
        truncation=np.zeros(n),
        occlusion=np.zeros(n),
        alpha=alpha[row].astype(np.float64),
        box2d=box2d[row].astype(np.float64),
        box3d=geometry.internal_to_file(np.asarray(box, dtype=np.float64).reshape(-1, 7)),
        score=np.asarray(score, dtype=np.float64),
    )
