"""IDF1 / IDP / IDR (``trackenv.metrics.identity``): by hand, and against py-motmetrics 1.4.0 and
TrackEval 1.3.0 fed the same boxes and 3D IoUs, on generated runs and the V2V4Real reference runs.
Also the two rules where KITTI's IDS differs from py-motmetrics' switches (docs/metrics.md).
"""

from __future__ import annotations

import numpy as np
import pytest
from libcheck import (
    crosscheck,
    frames,
    iou_matrix,
    make_table,
    motmetrics_overall,
    random_scene,
)

from trackenv.data.v2v4real import SeqMapEntry
from trackenv.metrics import EXTRA_KEYS, evaluate, iou_3d_matrix

BOX = np.array([1.5, 2.0, 4.0, 0.0, 0.0, 0.0, 0.0])  # h w l x y z ry


def rows(tid, frames, dx=0.0, score=1.0):
    return [dict(frame=f, id=tid, box=BOX + [0, 0, 0, dx, 0, 0, 0], score=score)
            for f in frames]


def run(gt_rows, trk_rows, n_frames, **kw):
    seqmap = [SeqMapEntry("0000", 0, n_frames - 1)]
    return evaluate({"0000": make_table(trk_rows)}, {"0000": make_table(gt_rows)}, seqmap, **kw)


def test_a_switch_halfway_halves_idf1():
    # one trajectory of 10 frames, tracked as id 1 for 6 frames then id 2 for 4: IDTP = 6
    r = run(rows(0, range(10)), rows(1, range(6)) + rows(2, range(6, 10)), 10)
    assert (r["IDTP"], r["IDFN"], r["IDFP"]) == (6, 4, 4)
    assert r["IDF1"] == pytest.approx(0.6) and r["IDP"] == r["IDR"] == pytest.approx(0.6)


def test_perfect_and_empty():
    gt = rows(0, range(4)) + rows(1, range(4), dx=20.0)
    r = run(gt, gt, 4)
    assert (r["IDF1"], r["IDP"], r["IDR"], r["IDFP"], r["IDFN"]) == (1.0, 1.0, 1.0, 0, 0)
    r = run(gt, [], 4)
    assert (r["IDF1"], r["IDTP"], r["IDFN"], r["IDFP"]) == (0.0, 0, 8, 0)


def test_pairs_outside_the_gate_are_not_identity_matches():
    # 1 m apart along x: IoU 3/5 passes 0.25 and 0.5, not 0.7
    gt, trk = rows(0, range(3)), rows(5, range(3), dx=1.0)
    assert run(gt, trk, 3, iou_threshold=0.5)["IDTP"] == 3
    r = run(gt, trk, 3, iou_threshold=0.7)
    assert (r["IDTP"], r["IDFN"], r["IDFP"]) == (0, 3, 3)


def test_result_has_the_extra_keys():
    r = run(rows(0, range(3)), rows(1, range(3)), 3)
    assert set(EXTRA_KEYS) <= set(r)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("iou_threshold", [0.25, 0.5])
def test_generated_runs_equal_both_libraries(seed, iou_threshold):
    ours, mm, te = crosscheck(*random_scene(seed), iou_threshold=iou_threshold)
    assert ours["IDTP"] > 0 and ours["IDFN"] > 0  # a non-trivial case
    for key, mm_key in (("IDF1", "idf1"), ("IDP", "idp"), ("IDR", "idr")):
        assert ours[key] == pytest.approx(mm[mm_key], abs=1e-12), key
        assert ours[key] == pytest.approx(te[key], abs=1e-12), key
    assert (ours["IDTP"], ours["IDFN"], ours["IDFP"]) == (te["IDTP"], te["IDFN"], te["IDFP"])
    # with no ignored box our CLEAR counts are motmetrics' as well
    assert (ours["TP"], ours["FP"], ours["FN"]) == (
        mm["num_detections"], mm["num_false_positives"], mm["num_misses"])


def test_reference_runs_equal_both_libraries(reference_crosscheck):
    ours, mm, te = reference_crosscheck
    assert ours["iGT"] == 0 and ours["iTR"] == 0  # strict: every box counted
    for key, mm_key in (("IDF1", "idf1"), ("IDP", "idp"), ("IDR", "idr")):
        assert ours[key] == pytest.approx(mm[mm_key], abs=1e-12), key
        assert ours[key] == pytest.approx(te[key], abs=1e-12), key
    assert (ours["IDTP"], ours["IDFN"], ours["IDFP"]) == (te["IDTP"], te["IDFN"], te["IDFP"])
    assert (ours["TP"], ours["FP"], ours["FN"]) == (
        mm["num_detections"], mm["num_false_positives"], mm["num_misses"])


def _switches(gt_rows, trk_rows, n_frames):
    seqmap = [SeqMapEntry("0000", 0, n_frames - 1)]
    entry = {"0000": frames(make_table(gt_rows), make_table(trk_rows), seqmap[0])}
    return run(gt_rows, trk_rows, n_frames)["IDS"], motmetrics_overall(entry, 0.25)["num_switches"]


def test_kitti_counts_a_switch_only_after_a_matched_frame():
    # matched to 1, missed, then matched to 2: motmetrics remembers 1 across the gap
    kitti, mm = _switches(rows(0, range(3)), rows(1, [0]) + rows(2, [2]), 3)
    assert (kitti, mm) == (0, 1)


def test_motmetrics_keeps_a_pairing_while_it_stays_in_the_gate():
    # frame 1: track 2 fits better (IoU 1) but track 1 is still in the gate (IoU 3/5);
    # KITTI's Hungarian takes 2 (a switch), motmetrics keeps 1, then switches at frame 2
    trk = rows(1, [0]) + rows(1, [1], dx=1.0) + rows(2, [1, 2])
    kitti, mm = _switches(rows(0, range(3)), trk, 3)
    assert kitti == 1 and mm == 1
    # track 1 stays in the gate for frames 1 and 2: no motmetrics switch, one KITTI switch
    trk = rows(1, [0]) + rows(1, [1, 2], dx=1.0) + rows(2, [1, 2])
    kitti, mm = _switches(rows(0, range(3)), trk, 3)
    assert (kitti, mm) == (1, 0)


def test_the_libraries_get_our_iou_matrix():
    tracks, labels, _ = random_scene(0)
    a, b = labels["0000"].box3d, tracks["0000"].box3d
    assert np.array_equal(iou_matrix(a, b), iou_3d_matrix(a, b))
