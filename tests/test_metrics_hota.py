"""HOTA, DetA, AssA, LocA (``trackenv.metrics.hota``): by hand, and against TrackEval 1.3.0 fed the
same boxes and 3D IoUs, on generated runs and the V2V4Real reference runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from libcheck import crosscheck, make_table, random_scene

from trackenv.data.v2v4real import SeqMapEntry
from trackenv.metrics import evaluate
from trackenv.metrics.hota import ALPHAS, hota_counts, hota_fields
from trackenv.metrics.identity import IdData

BOX = np.array([1.5, 2.0, 4.0, 0.0, 0.0, 0.0, 0.0])  # h w l x y z ry
HOTA_KEYS = ("HOTA", "DetA", "AssA", "LocA")


def rows(tid, frames, dx=0.0):
    return [dict(frame=f, id=tid, box=BOX + [0, 0, 0, dx, 0, 0, 0], score=1.0) for f in frames]


def run(gt_rows, trk_rows, n_frames):
    seqmap = [SeqMapEntry("0000", 0, n_frames - 1)]
    return evaluate({"0000": make_table(trk_rows)}, {"0000": make_table(gt_rows)}, seqmap)


def test_alphas_are_trackevals():
    assert ALPHAS.size == 19 and ALPHAS[0] == pytest.approx(0.05) and ALPHAS[-1] == pytest.approx(
        0.95)


def test_perfect_tracker_scores_one():
    gt = rows(0, range(4)) + rows(1, range(4), dx=20.0)
    r = run(gt, gt, 4)
    assert all(r[k] == pytest.approx(1.0) for k in HOTA_KEYS)


def test_a_switch_halfway_halves_assa():
    # exact boxes: DetA = 1 at every alpha; each (gt, track) pair has 2 matches of
    # |gt| + |trk| - 2 = 4: association 1/2, so AssA = 1/2 and HOTA = sqrt(1/2)
    r = run(rows(0, range(4)), rows(1, range(2)) + rows(2, range(2, 4)), 4)
    assert r["DetA"] == pytest.approx(1.0) and r["AssA"] == pytest.approx(0.5)
    assert r["HOTA"] == pytest.approx(math.sqrt(0.5)) and r["LocA"] == pytest.approx(1.0)


def test_localization_threshold_sweep():
    # 1.2 m apart along x: IoU = 2.8 * 2 * 1.5 / (2 * 12 - 8.4) = 7/13 everywhere: true
    # positives at the 10 alphas <= 0.5, none above (where TrackEval's LocA is 1e-10 / 1e-10)
    r = run(rows(0, range(3)), rows(1, range(3), dx=1.2), 3)
    assert r["DetA"] == pytest.approx(10 / 19) and r["AssA"] == pytest.approx(10 / 19)
    assert r["LocA"] == pytest.approx((10 * 7 / 13 + 9) / 19)


def test_empty_run_counts_every_box_as_missed():
    data = IdData(gt_id=np.zeros(3, dtype=np.int64), trk_id=np.zeros(0, dtype=np.int64),
                  n_gt_ids=1, n_trk_ids=0, pair_gt=np.zeros(0, dtype=np.int64),
                  pair_trk=np.zeros(0, dtype=np.int64), pair_sim=np.zeros(0),
                  pair_frame=np.zeros(0, dtype=np.int64))
    c = hota_counts(data)
    assert (c.fn == 3).all() and (c.tp == 0).all()
    assert hota_fields(c) == {"HOTA": 0.0, "DetA": 0.0, "AssA": 0.0, "LocA": 1.0}


def test_bad_id_data_is_rejected():
    with pytest.raises(ValueError, match="pair_sim must be > 0"):
        IdData(gt_id=np.zeros(1, dtype=np.int64), trk_id=np.zeros(1, dtype=np.int64),
               n_gt_ids=1, n_trk_ids=1, pair_gt=np.zeros(1, dtype=np.int64),
               pair_trk=np.zeros(1, dtype=np.int64), pair_sim=np.zeros(1),
               pair_frame=np.zeros(1, dtype=np.int64))


@pytest.mark.parametrize("seed", range(4))
def test_generated_runs_equal_trackeval(seed):
    ours, _, te = crosscheck(*random_scene(seed))
    assert 0.0 < ours["HOTA"] < 1.0
    for key in HOTA_KEYS:
        assert ours[key] == pytest.approx(te[key], abs=1e-12), key


def test_reference_runs_equal_trackeval(reference_crosscheck):
    ours, _, te = reference_crosscheck
    for key in HOTA_KEYS:
        assert ours[key] == pytest.approx(te[key], abs=1e-12), key
