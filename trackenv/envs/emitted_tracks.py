"""The emitted tracks of a tracker step as the observation's flat keys (:data:`TRACK_KEYS`,
``(B, M, ...)``): in output order (decreasing creation index, :func:`trackenv.tracker.
ordered_slots`), padded to ``M`` slots, on either backend (torch keeps ``tracks_box``'s
gradient; numpy in one compiled loop)."""

from __future__ import annotations

import numba
import numpy as np

from trackenv import tracker
from trackenv.backend import backend_for, to_numpy
from trackenv.envs.env_config import TRACK_KEYS

__all__ = ["empty_tracks", "output_tracks"]


def empty_tracks(xp, batch: int, slots: int, fdt) -> dict:
    """:data:`TRACK_KEYS` of no track ``(B, slots, ...)`` in the backend ``xp`` (float dtype
    ``fdt``): the observation after a reset."""
    i64, flag = xp.int64, xp.bool_
    return {"tracks_box": xp.zeros((batch, slots, 7), fdt),
            "tracks_track_id": xp.zeros((batch, slots), i64) - 1,
            "tracks_score": xp.zeros((batch, slots), fdt),
            "tracks_valid": xp.zeros((batch, slots), flag),
            "tracks_row": xp.zeros((batch, slots), i64) - 1}


def _placed(a, where, fill, slots: int):
    """``a (B, K, ...)`` at the emitted slots, in output order, ``fill`` elsewhere -> ``(B,
    slots, ...)`` (``where = (env, m, slot)``, :func:`trackenv.tracker.ordered_slots`; torch,
    ``index_put``: keeps gradients)."""
    env, m, slot = where
    shape = (a.shape[0], slots) + tuple(a.shape[2:])
    return a.new_full(shape, fill).index_put((env, m), a[env, slot])


@numba.njit(cache=True, nogil=True)
def _placed_tracks(env, m, slot, box, track_id, score, row, slots: int):
    """:func:`_placed` of the five :data:`TRACK_KEYS` on the numpy path, in one compiled loop
    (the same values)."""
    batch = box.shape[0]
    out_box = np.zeros((batch, slots, box.shape[2]), box.dtype)
    out_id, out_row = np.full((batch, slots), -1, np.int64), np.full((batch, slots), -1, np.int64)
    out_score = np.zeros((batch, slots), score.dtype)
    valid = np.zeros((batch, slots), np.bool_)
    for e in range(len(env)):
        b, i, k = env[e], m[e], slot[e]
        out_box[b, i] = box[b, k]
        out_id[b, i], out_score[b, i], valid[b, i], out_row[b, i] = \
            track_id[b, k], score[b, k], True, row[b, k]
    return out_box, out_id, out_score, valid, out_row


def _placed_compiled(where, out, slots: int) -> dict:
    """:func:`output_tracks` on the numpy path (:func:`_placed_tracks`)."""
    return dict(zip(TRACK_KEYS, _placed_tracks(*where, out["box"], out["track_id"], out["score"],
                                               out["extra"]["row"], slots), strict=True))


def _placed_arrays(where, out, slots: int) -> dict:
    """:func:`output_tracks` on torch (:func:`_placed`, keeps ``tracks_box``'s gradient)."""
    return {
        "tracks_box": _placed(out["box"], where, 0.0, slots),
        "tracks_track_id": _placed(out["track_id"], where, -1, slots),
        "tracks_score": _placed(out["score"], where, 0.0, slots),
        "tracks_valid": _placed(out["emit"], where, False, slots),
        "tracks_row": _placed(out["extra"]["row"], where, -1, slots),
    }


def output_tracks(out, slots: int) -> dict:
    """The emitted tracks of a tracker step in output order (decreasing creation index), padded
    to ``slots`` (:data:`TRACK_KEYS`; ``tracks_row``: the data row of the track's last matched
    detection), in the backend of ``out``. ``tracks_box`` keeps its gradient."""
    emit = out["emit"]
    n_emit = int(emit.sum(1).max())
    if n_emit > slots:
        raise RuntimeError(f"{n_emit} tracks emitted in one frame, more than the {slots} output "
                           f"slots (EnvConfig.max_tracks)")
    xp = backend_for(emit)
    where = tuple(map(xp.asarray, tracker.ordered_slots(to_numpy(emit), to_numpy(out["order"]))))
    return xp.form(_placed_compiled, _placed_arrays)(where, out, slots)
