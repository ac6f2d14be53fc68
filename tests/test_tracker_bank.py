"""The track bank's contract: methods return new banks and never change what they were given
(a fresh bank excepted, on numpy), the two backends agree bit for bit method by method, the
dict and TensorDict forms share memory, and bad shapes are errors naming the field."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scenes import random_frames

from trackenv.backend import NUMPY, TORCH
from trackenv.tracker import FrameInputs, TrackBank, TrackerConfig, step_frame
from trackenv.tracker.step_inputs import CavDetections, FilterConstants


def _frames(n_frames=6, seed=0):
    """Random frames ``(boxes, score, mask)`` (numpy float64) of objects moving along x."""
    return random_frames(n_frames, seed=seed)


def _running_bank(config, n_frames=4):
    """A numpy bank after ``n_frames`` steps (tracks, dead slots, carried extra)."""
    bank = TrackBank.empty(2, config)
    for boxes, score, mask in _frames(n_frames):
        row = np.arange(mask.size).reshape(mask.shape)
        bank, _ = step_frame(bank, FrameInputs(boxes, score, mask, extra={"row": row}), config)
    return bank


def _snapshot(bank: TrackBank) -> dict:
    arrays = {k: np.array(v, copy=True) for k, v in bank.to_dict().items() if k != "extra"}
    arrays.update({f"extra.{k}": np.array(v, copy=True) for k, v in bank.extra.items()})
    return arrays


def _assert_unchanged(bank: TrackBank, before: dict) -> None:
    for key, value in _snapshot(bank).items():
        np.testing.assert_array_equal(value, before[key], err_msg=key)


def _dets(bank, frame, c, consts):
    """CAV ``c``'s detections of ``frame`` as the step hands them to the bank."""
    boxes, score, mask = frame
    xp = bank.xp
    shape = mask.shape[::2]
    return CavDetections(boxes=xp.asarray(boxes[:, c]), score=xp.asarray(score[:, c]),
                         r=xp.broadcast_to(consts.r, shape + (7,)),
                         p0=xp.broadcast_to(consts.p0, shape + (10,)),
                         extra={}, cav=c)


def _match_all(bank):
    """``t2d (B, K)``: the first live slots take detections 0, 1, ... (at most 4)."""
    alive = NUMPY.asarray(bank.alive)
    t2d = np.full(alive.shape, -1, dtype=np.int64)
    for b in range(alive.shape[0]):
        slots = np.flatnonzero(alive[b])[:4]
        t2d[b, slots] = np.arange(len(slots))
    return t2d


@pytest.mark.parametrize("preset", ["ab3dmot", "dmstrack"])
def test_methods_never_change_the_bank_they_are_called_on(preset):
    config = TrackerConfig.preset(preset, dtype="float64")
    bank = _running_bank(config)
    before = _snapshot(bank)
    consts = FilterConstants.of(config, NUMPY)
    dets = _dets(bank, _frames(1, seed=5)[0], 1, consts)
    assert not bank.fresh
    bank.predict(consts)
    bank.moved(np.full((2, 5), 0.1))
    updated = bank.update(_match_all(bank), dets, consts)  # not fresh: the update copies
    born, slot = bank.birth(np.array([0, 1]), np.array([2, 3]), dets, consts)
    bank.compact(np.array([3, 60]), config)
    bank.terminated(NUMPY.asarray(bank.alive))
    bank.output(config)
    bank.deaths(config)
    bank.with_extra({"new": np.zeros((2, 2, 4, 3))})
    _assert_unchanged(bank, before)
    assert not np.array_equal(updated.x, bank.x) and len(slot) == 2
    assert born.alive[0, slot[0]] and born.alive[1, slot[1]]


def test_a_step_leaves_the_callers_arrays_alone_on_both_backends():
    config = TrackerConfig.preset("dmstrack", dtype="float64", capacity=3)  # grows too
    for xp in (NUMPY, TORCH):
        bank = _running_bank(config).to_backend(xp)
        before = _snapshot(bank.to_backend(NUMPY))
        boxes, score, mask = _frames(1, seed=9)[0]
        new, out = step_frame(bank, FrameInputs(xp.asarray(boxes), xp.asarray(score), mask,
                                                extra={"row": xp.asarray(np.ones(mask.shape,
                                                                               np.int64))}),
                              config)
        _assert_unchanged(bank.to_backend(NUMPY), before)
        assert not new.fresh and out["det_track"].shape == mask.shape


def test_predict_returns_a_fresh_bank_that_the_numpy_update_writes_into():
    config = TrackerConfig.preset("ab3dmot")
    bank = _running_bank(config)
    consts = FilterConstants.of(config, NUMPY)
    predicted = bank.predict(consts)
    assert predicted.fresh and all(getattr(predicted, k) is not getattr(bank, k)
                                   for k in ("x", "Pc", "score", "alive", "hits", "cavs"))
    dets = _dets(predicted, _frames(1, seed=5)[0], 0, consts)
    updated = predicted.update(_match_all(predicted), dets, consts)
    assert updated.x is predicted.x and updated.fresh  # in place: no copy per CAV
    on_torch = predicted.to_backend(TORCH)  # the torch path never writes in place
    consts_t = FilterConstants.of(config, TORCH)
    dets_t = _dets(on_torch, _frames(1, seed=5)[0], 0, consts_t)
    assert on_torch.update(_match_all(on_torch), dets_t, consts_t).x is not on_torch.x


@pytest.mark.parametrize("preset", ["ab3dmot", "dmstrack"])
def test_each_method_gives_the_same_bits_on_both_backends(preset):
    config = TrackerConfig.preset(preset, score_mode="mean")
    bank = _running_bank(config)
    frame = _frames(1, seed=3)[0]
    results = {}
    for xp in (NUMPY, TORCH):
        consts = FilterConstants.of(config, xp)
        start = bank.to_backend(xp)
        fdt = NUMPY.float_dtype(config)  # the inputs in the filter's dtype
        dets = _dets(start, tuple(np.asarray(f, dtype=fdt) if f.dtype.kind == "f" else f
                                  for f in frame), 1, consts)
        stages = []  # snapshots right away: a fresh numpy bank is reused by the next stage
        predicted = start.predict(consts).moved(np.full((2, 5), 0.05))
        stages.append(_snapshot(predicted.to_backend(NUMPY)))
        updated = predicted.update(_match_all(predicted), dets, consts)
        stages.append(_snapshot(updated.to_backend(NUMPY)))
        born, _ = updated.birth(np.array([0, 0, 1]), np.array([1, 3, 0]), dets, consts)
        stages.append(_snapshot(born.to_backend(NUMPY)))
        compacted = born.deaths(config).compact(np.array([5, 70]), config)
        stages.append(_snapshot(compacted.to_backend(NUMPY)))
        results[xp.name] = stages
    for stage, (a, b) in enumerate(zip(results["numpy"], results["torch"], strict=True)):
        assert a.keys() == b.keys()
        for key, value in a.items():
            np.testing.assert_array_equal(value, b[key], err_msg=f"stage {stage}: {key}")
    assert results["numpy"][3]["x"].shape[1] >= 70  # compact grew the slots


def test_dict_and_tensordict_forms_share_memory():
    config = TrackerConfig.preset("dmstrack")
    bank = _running_bank(config)
    as_dict = bank.to_dict()
    assert set(as_dict) == set(TrackBank.empty(2, config).to_dict()) and as_dict["x"] is bank.x
    again = TrackBank.from_dict(as_dict)
    assert again.x is bank.x and again.extra is bank.extra and not again.fresh
    state = bank.to_tensordict()
    assert np.shares_memory(state["x"].numpy(), bank.x)
    assert np.shares_memory(state["extra", "row"].numpy(), bank.extra["row"])
    back = TrackBank.from_tensordict(state, NUMPY)
    assert np.shares_memory(back.x, bank.x) and set(back.extra) == {"row"}
    assert isinstance(TrackBank.from_tensordict(state, TORCH).x, torch.Tensor)
    assert TrackBank.of(state).x.shape == bank.x.shape and TrackBank.of(bank) is bank


def test_bad_shapes_are_errors_naming_the_field():
    config = TrackerConfig.preset("ab3dmot")
    bank = TrackBank.empty(2, config, capacity=4)
    with pytest.raises(ValueError, match=r"TrackBank.hits must have the slots' shape"):
        bank.replace(hits=np.zeros((2, 5), np.int64))
    with pytest.raises(ValueError, match=r"TrackBank.next_id must have shape \(B,\)"):
        bank.replace(next_id=np.zeros(3, np.int64))
    with pytest.raises(ValueError, match=r"TrackBank.extra\['row'\]"):
        bank.replace(extra={"row": np.zeros((2, 3))})
    with pytest.raises(ValueError, match="a bank dict has the keys"):
        TrackBank.from_dict({"x": bank.x})
    with pytest.raises(ValueError, match=r"score \(B, C, D\) must match the mask's shape"):
        FrameInputs(np.zeros((1, 2, 3, 7)), np.zeros((1, 2, 4)), np.zeros((1, 2, 3), bool))
    with pytest.raises(ValueError, match=r"FrameInputs.mask must be \(B, C, D\)"):
        FrameInputs(np.zeros((1, 3, 7)), np.zeros((1, 3)), np.zeros((1, 3), bool))


def test_shrunk_keeps_the_live_tracks_and_steps_the_same():
    """A bank grown for a crowd and mostly dead: ``shrunk`` holds the same live tracks in
    creation order in fewer slots, leaves its input alone, and the next steps give the same
    outputs bitwise; a dense bank is returned as it is."""
    config = TrackerConfig.preset("dmstrack", dtype="float64", capacity=4)
    empty = TrackBank.empty(2, config)
    assert empty.shrunk(config) is empty  # at its configured capacity already
    doubled = empty._grown(2 * config.capacity, config)
    assert doubled.shrunk(config) is doubled  # grown once, not for a crowd: left alone
    bank = _running_bank(config)._grown(64, config)
    kill = np.zeros(bank.alive.shape, dtype=bool)
    kill[:, 1:] = True  # one live track per environment at most
    sparse = bank.terminated(kill)
    before = _snapshot(sparse)
    small = sparse.shrunk(config)
    _assert_unchanged(sparse, before)
    assert small.capacity == config.capacity < sparse.capacity
    for b in range(2):
        for key in ("x", "Pc", "score", "track_id", "order", "hits"):
            old, new = getattr(sparse, key)[b], getattr(small, key)[b]
            np.testing.assert_array_equal(new[small.alive[b]], old[sparse.alive[b]], err_msg=key)
    emitted = 0
    for frame in _frames(3, seed=5):
        inputs = FrameInputs(*frame, extra={"row": np.zeros(frame[2].shape, dtype=np.int64)})
        sparse, out_a = step_frame(sparse, inputs, config)
        small, out_b = step_frame(small, inputs, config)
        for b in range(2):
            order_a = out_a["order"][b][out_a["emit"][b]]
            order_b = out_b["order"][b][out_b["emit"][b]]
            np.testing.assert_array_equal(np.sort(order_a), np.sort(order_b))
            by_a, by_b = np.argsort(order_a), np.argsort(order_b)
            for key in ("box", "score", "track_id"):
                np.testing.assert_array_equal(out_a[key][b][out_a["emit"][b]][by_a],
                                              out_b[key][b][out_b["emit"][b]][by_b])
        emitted += int(out_a["emit"].sum())
    assert emitted > 0
