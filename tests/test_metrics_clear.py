"""Hand-built sequences with known CLEAR / trajectory counts (``trackenv.metrics.clear``)."""

from __future__ import annotations

import numpy as np
import pytest

from trackenv.data.v2v4real import SeqMapEntry, TrackTable
from trackenv.metrics import evaluate
from trackenv.metrics.clear import PROTOCOLS, EvalParams, evaluate_call, prepare_run

H, W, L = 1.5, 2.0, 4.0  # box size; two boxes 1 m apart along x have IoU 3/5


def table(rows) -> TrackTable:
    """Rows ``dict(frame, id, x[, z, y, score, type, occ, trunc, box2d])`` -> a TrackTable."""
    n = len(rows)

    def col(key, default):
        return [r.get(key, default) for r in rows]

    box3d = np.array([[H, W, L, r["x"], r.get("y", 0.0), r.get("z", 0.0), 0.0] for r in rows])
    return TrackTable(
        frame=np.array(col("frame", 0), dtype=np.int64),
        track_id=np.array(col("id", 0), dtype=np.int64),
        type=np.array(col("type", "Car"), dtype=object),
        truncation=np.array(col("trunc", 0.0), dtype=np.float64),
        occlusion=np.array(col("occ", 0.0), dtype=np.float64),
        alpha=np.zeros(n),
        box2d=np.array(col("box2d", (0.0, 0.0, 0.0, 0.0)), dtype=np.float64).reshape(n, 4),
        box3d=box3d.reshape(n, 7),
        score=np.array(col("score", 1.0), dtype=np.float64),
    )


def run(gt_rows, trk_rows, n_frames, **kw) -> dict:
    seqmap = [SeqMapEntry("0000", 0, n_frames - 1)]
    return evaluate({"0000": table(trk_rows)}, {"0000": table(gt_rows)}, seqmap, **kw)


def gt_track(tid, frames, x=0.0, **extra):
    return [dict(frame=f, id=tid, x=x, **extra) for f in frames]


def test_perfect_tracker():
    gt = gt_track(1, range(5)) + gt_track(2, range(5), x=20.0)
    r = run(gt, gt, 5)
    assert (r["TP"], r["FP"], r["FN"], r["IDS"], r["FRAG"]) == (10, 0, 0, 0, 0)
    assert r["MOTA"] == 1.0 and r["MT"] == 1.0 and r["ML"] == 0.0
    assert r["MOTP"] == pytest.approx(1.0) and r["MODP"] == pytest.approx(1.0)
    assert (r["GT"], r["GT_trajectories"], r["TR"], r["TR_trajectories"]) == (10, 2, 10, 2)


def test_id_switch_counts_one_ids_and_one_frag():
    gt = gt_track(10, range(4))
    trk = gt_track(1, [0, 1]) + gt_track(2, [2, 3])  # g = [1, 1, 2, 2]
    r = run(gt, trk, 4)
    assert (r["IDS"], r["FRAG"], r["TP"], r["FN"]) == (1, 1, 4, 0)
    assert r["MOTA"] == pytest.approx(1 - 1 / 4)
    assert r["MT"] == 1.0


def test_gap_is_a_fragmentation_not_a_switch():
    gt = gt_track(10, range(4))
    r = run(gt, gt_track(1, [0, 2, 3]), 4)  # g = [1, -1, 1, 1]
    assert (r["IDS"], r["FRAG"], r["FN"]) == (0, 1, 1)
    assert (r["MT"], r["PT"], r["ML"]) == (0.0, 1.0, 0.0)  # 3/4 tracked: partially


def test_switch_across_a_gap_is_not_counted_as_ids():
    # g = [1, -1, 2, 2]: the reference needs g[f-1] != -1 for an IDS
    r = run(gt_track(10, range(4)), gt_track(1, [0]) + gt_track(2, [2, 3]), 4)
    assert (r["IDS"], r["FRAG"]) == (0, 1)


def test_frag_at_the_last_frame():
    # g = [1, 1, 1, 2]: the switch at the last frame is one IDS and one FRAG
    r = run(gt_track(10, range(4)), gt_track(1, [0, 1, 2]) + gt_track(2, [3]), 4)
    assert (r["IDS"], r["FRAG"]) == (1, 1)


def test_mostly_tracked_boundaries():
    gt = (gt_track(1, range(5)) + gt_track(2, range(5), x=20.0) + gt_track(3, range(6), x=40.0)
          + gt_track(4, range(5), x=60.0))
    trk = (gt_track(1, range(5))  # 5/5 > 0.8: MT
           + gt_track(2, range(4), x=20.0)  # 4/5 = 0.8 is not above 0.8: PT
           + gt_track(3, [0], x=40.0))  # 1/6 < 0.2: ML; track 4 never matched: ML
    r = run(gt, trk, 6)
    assert (r["MT"], r["PT"], r["ML"]) == (0.25, 0.25, 0.5)


def test_ignored_ground_truth():
    gt = gt_track(1, range(3)) + gt_track(2, range(3), x=20.0, occ=3)  # occlusion > 2: ignored
    trk = gt_track(1, range(3)) + gt_track(2, [0], x=20.0)
    r = run(gt, trk, 3)
    assert (r["TP"], r["iTP"], r["FN"], r["iFN"], r["iGT"], r["GT"]) == (4, 1, 0, 2, 3, 6)
    assert r["MOTA"] == 1.0  # n_gt = 3, no error
    assert r["MT"] == 1.0  # the wholly ignored trajectory is left out


def test_neighbour_class_and_dontcare_are_ignored_in_both_protocols():
    gt = gt_track(1, range(2)) + [dict(frame=0, id=-1, x=50.0, type="DontCare",
                                       box2d=(0, 0, 100, 100))]
    trk = (gt_track(1, range(2))
           + [dict(frame=0, id=7, x=80.0, type="Van", box2d=(0, 0, 50, 50)),  # neighbour class
              dict(frame=0, id=8, x=90.0, box2d=(10, 10, 60, 60)),  # inside the DontCare box
              dict(frame=1, id=9, x=99.0, type="Pedestrian")])  # other class: not loaded
    for protocol in PROTOCOLS:
        r = run(gt, trk, 2, protocol=protocol)
        assert (r["FP"], r["iTR"], r["TR"], r["TR_trajectories"]) == (0, 2, 4, 3), protocol


def test_small_unmatched_box_is_ignored_only_under_reference():
    gt = gt_track(1, range(2))
    trk = gt_track(1, range(2)) + [dict(frame=1, id=5, x=30.0),  # 2D height 0 <= 25 px
                                   dict(frame=1, id=6, x=40.0, box2d=(0, 0, 10, 40))]  # 40 px
    ref, strict = run(gt, trk, 2), run(gt, trk, 2, protocol="strict")
    assert (ref["FP"], ref["iTR"]) == (1, 1)
    assert (strict["FP"], strict["iTR"]) == (2, 0)
    assert ref["FAR"] == pytest.approx(1 / 2) and strict["FAR"] == pytest.approx(2 / 2)


def sticky_case():
    """g is covered by X (score .9, IoU .6) and, in frame 0 only, by Y (score .5, IoU 1)."""
    gt = gt_track(10, range(4)) + gt_track(11, range(4), x=20.0)
    trk = (gt_track(1, range(4), x=1.0, score=0.9)  # X
           + [dict(frame=0, id=2, x=0.0, score=0.5)]  # Y
           + gt_track(3, range(4), x=20.0, score=0.5)  # Z covers h
           + [dict(frame=0, id=4, x=50.0, score=0.9)])  # W: never matched
    return gt, trk


def test_sticky_valid_flag_makes_a_once_matched_box_a_false_positive():
    gt, trk = sticky_case()
    seqmap = [SeqMapEntry("0000", 0, 3)]
    prepared = prepare_run({"0000": table(trk)}, {"0000": table(gt)}, seqmap, EvalParams())
    ref = PROTOCOLS["reference"]
    fresh = np.zeros(prepared.trk_frame.size, dtype=bool)
    low, _ = evaluate_call(prepared, 0.5, fresh, ref)
    assert low.fp == 0  # X's frame-0 box, never matched before, is ignored (2D height 0)
    _, flags = evaluate_call(prepared, 0.9, fresh, ref)  # without Y, X matches g in frame 0
    low_after, _ = evaluate_call(prepared, 0.5, flags, ref)
    assert low_after.fp == 1  # the same box is now a false positive


def test_sweep_on_the_sticky_case():
    gt, trk = sticky_case()
    ref, strict = run(gt, trk, 4), run(gt, trk, 4, protocol="strict")
    # TP scores .9 x3, .5 x5 over 8 GT: levels 1/40..7/40 at thresholds .9, .9, .5 x5
    for r in (ref, strict):
        assert [p["threshold"] for p in r["per_threshold"]] == [0.9, 0.9] + [0.5] * 5
        assert [p["recall_level"] for p in r["per_threshold"]] == pytest.approx(
            [k / 40 for k in range(1, 8)])
        assert r["num_recall_points"] == 7
        assert r["best_threshold"] == 0.5 and r["best_recall_level"] == pytest.approx(3 / 40)
    # at .9 only X (and W) survive: TP 4, FN 4; at .5: TP 8, one IDS (Y then X on g)
    assert [(p["TP"], p["FN"], p["FP"], p["IDS"]) for p in ref["per_threshold"]] == (
        [(4, 4, 0, 0)] * 2 + [(8, 0, 1, 1)] * 5)
    assert [p["FP"] for p in strict["per_threshold"]] == [1, 1] + [2] * 5
    assert (ref["FP"], ref["MOTA"]) == (1, pytest.approx(0.75))
    assert (strict["FP"], strict["MOTA"]) == (2, pytest.approx(0.625))
    # AMOTA = sum of MOTA_k / 40 whatever the number of points
    assert ref["AMOTA"] == pytest.approx((2 * 0.5 + 5 * 0.75) / 40)
    assert strict["AMOTA"] == pytest.approx((2 * 0.375 + 5 * 0.625) / 40)
    assert ref["sAMOTA"] == pytest.approx(7 / 40)
    # MOTP at .5: Y-g 1.0, X-g 0.6 x3, Z-h 1.0 x4
    assert ref["MOTP"] == pytest.approx((1.0 + 3 * 0.6 + 4.0) / 8)
    assert ref["AMOTP"] == pytest.approx((2 * 0.6 + 5 * ref["MOTP"]) / 40)


def test_track_score_is_the_mean_over_the_track():
    # track 1 scores .2 and .8 (mean .5); at threshold .7 the whole track goes, not one box
    gt = gt_track(10, range(2)) + gt_track(11, range(2), x=20.0)
    trk = [dict(frame=0, id=1, x=0.0, score=0.2), dict(frame=1, id=1, x=0.0, score=0.8)]
    trk += gt_track(2, range(2), x=20.0, score=0.7)
    r = run(gt, trk, 2)
    assert [p["threshold"] for p in r["per_threshold"]] == [0.7, 0.5, 0.5]
    assert [(p["TP"], p["FN"]) for p in r["per_threshold"]] == [(2, 2), (4, 0), (4, 0)]
    seqmap = [SeqMapEntry("0000", 0, 1)]
    prepared = prepare_run({"0000": table(trk)}, {"0000": table(gt)}, seqmap, EvalParams())
    np.testing.assert_allclose(prepared.trk_score, [0.5, 0.7, 0.5, 0.7])


def test_hungarian_prefers_more_matches_then_lower_cost():
    # a overlaps g1 (IoU 1) and g2 (IoU .6); b overlaps g1 only (IoU 2.5/5.5):
    # greedy on IoU would leave g2 unmatched, the optimal assignment matches both
    gt = [dict(frame=0, id=1, x=0.0), dict(frame=0, id=2, x=1.0)]
    trk = [dict(frame=0, id=5, x=0.0), dict(frame=0, id=6, x=-1.5)]
    r = run(gt, trk, 1)
    assert (r["TP"], r["FN"]) == (2, 0)
    assert r["MOTP"] == pytest.approx((0.6 + 2.5 / 5.5) / 2)


def test_modp_counts_frames_without_matches_as_one():
    gt = [dict(frame=0, id=1, x=0.0), dict(frame=1, id=1, x=0.0)]
    trk = [dict(frame=0, id=5, x=1.0)]  # frame 0: IoU .6; frame 1: no match; frame 2: empty
    r = run(gt, trk, 3)
    assert r["MODP"] == pytest.approx((0.6 + 1.0 + 1.0) / 3)
    assert r["MOTP"] == pytest.approx(0.6)


def test_validation_errors():
    gt = gt_track(1, range(2))
    with pytest.raises(ValueError, match="protocol"):
        run(gt, gt, 2, protocol="lenient")
    with pytest.raises(ValueError, match="category"):
        run(gt, gt, 2, category="truck")
    with pytest.raises(ValueError, match="iou_threshold"):
        run(gt, gt, 2, iou_threshold=0.0)
    with pytest.raises(ValueError, match="outside the sequence map"):
        run(gt, gt, 1)
    with pytest.raises(ValueError, match="track id -1"):
        run(gt, [dict(frame=0, id=-1, x=0.0)], 2)
    with pytest.raises(ValueError, match="0001 of the sequence map has no labels"):
        evaluate({"0000": table(gt)}, {"0000": table(gt)},
                 [SeqMapEntry("0000", 0, 1), SeqMapEntry("0001", 0, 1)])


def test_empty_tracker_and_empty_ground_truth():
    r = run(gt_track(1, range(3)), [], 3)
    assert (r["TP"], r["FN"], r["MOTA"], r["ML"], r["AMOTA"]) == (0, 3, 0.0, 1.0, 0.0)
    assert (r["best_threshold"], r["num_recall_points"]) == (-10000.0, 0)  # nothing beat 0
    r = run([], gt_track(1, range(3)), 3, protocol="strict")
    assert r["FP"] == 3 and r["MOTA"] == -np.inf  # no ground truth: MOTA undefined
