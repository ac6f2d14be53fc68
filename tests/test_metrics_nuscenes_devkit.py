"""The nuScenes tracking metrics equal nuscenes-devkit 1.2.0's (``nuscenes.eval.tracking``) on
generated runs: every per-class field, the mean over the classes and each class's 40-point
curves (thresholds, recall points, the per-threshold fields), to 1e-9. Skipped without the
devkit (``pip install nuscenes-devkit==1.2.0 --no-deps`` plus scikit-learn, pyquaternion,
cachetools: ``docs/metrics.md``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("nuscenes.eval.tracking.algo", reason="nuscenes-devkit not importable",
                    exc_type=ImportError)

from nusc_devkit import KEYS, devkit_evaluate  # noqa: E402
from nusc_scenes import random_nusc_run, table  # noqa: E402

from trackenv.data.v2v4real import SeqMapEntry  # noqa: E402
from trackenv.metrics import NuscParams, evaluate_nuscenes  # noqa: E402

TOL = 1e-9
SMALL_RANGE = {"car": 8.0, "pedestrian": 6.5, "truck": 10.0, "bus": 9.0, "trailer": 7.0}


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= TOL


def assert_devkit_equal(tracks, labels, seqmap, class_range=None):
    ours = evaluate_nuscenes(tracks, labels, seqmap, NuscParams(class_range=class_range))
    classes = list(ours["classes"])
    per_class, mean, md_list = devkit_evaluate(tracks, labels, seqmap, classes, class_range)
    for c in classes:
        for key, value in per_class[c].items():
            assert _same(ours["classes"][c][key], value), (c, key, ours["classes"][c][key], value)
        rows = ours["classes"][c]["per_threshold"]
        md = md_list[c]
        if not rows:  # a class without ground truth: the devkit's curves are all nan
            assert np.isnan(md.mota).all()
            continue
        ours_curves = {"confidence": [r["threshold"] for r in rows],
                       "recall_hypo": [r["recall_point"] for r in rows]}
        ours_curves.update({m: [r[KEYS[m]] for r in rows] for m in KEYS
                            if m not in ("amota", "amotp")})
        for m, values in ours_curves.items():
            np.testing.assert_allclose(values, np.asarray(md.get_metric(m), dtype=float),
                                       rtol=0, atol=TOL, equal_nan=True, err_msg=f"{c} {m}")
    for key, value in mean.items():
        assert _same(ours["mean"][key], value), ("mean", key, ours["mean"][key], value)
    return ours


@pytest.mark.parametrize("seed", [0, 1])
def test_generated_runs_equal_the_devkit(seed):
    ours = assert_devkit_equal(*random_nusc_run(seed))
    fields = ours["classes"]
    # the run has what it claims: switches, fragments, a class without ground truth (bus), one
    # without tracks (trailer), repeated thresholds (tied scores)
    assert fields["car"]["IDS"] + fields["pedestrian"]["IDS"] > 0
    assert fields["car"]["FRAG"] + fields["pedestrian"]["FRAG"] > 0
    assert math.isnan(fields["bus"]["AMOTA"]) and fields["trailer"]["AMOTA"] == 0.0
    thresholds = [r["threshold"] for r in fields["pedestrian"]["per_threshold"]]
    assert len(set(thresholds)) < len(thresholds)


@pytest.mark.parametrize("seed", [3])
def test_generated_runs_with_class_ranges_equal_the_devkit(seed):
    assert_devkit_equal(*random_nusc_run(seed), class_range=SMALL_RANGE)


def test_recall_below_the_first_point_and_filled_in_boxes_equal_the_devkit():
    """A class whose recall stays below 10 % (every point unreached: the devkit's worst values),
    ground truth with gaps the devkit fills in by its weights, a track filled in over a gap."""
    seqmap = [SeqMapEntry("0000", 0, 9)]
    gt = [(f, 0, "Car", (9.0 * f / 3 if f <= 3 else 9.0, 0.0, 5.0), -1.0) for f in (0, 3, 4, 5)]
    gt += [(f, o, "Truck", (20.0 + 4 * o, 0.0, 1.0 * f), -1.0) for o in range(4)
           for f in range(10)]
    trk = [(1, 7, "Car", (6.0, 0.0, 5.0), 0.9), (5, 7, "Car", (9.3, 0.0, 5.0), 0.4),
           (2, 8, "Truck", (20.2, 0.0, 2.0), 0.7), (0, 9, "Truck", (50.0, 0.0, 0.0), 0.8)]
    tracks, labels = {"0000": table(trk)}, {"0000": table(gt)}
    ours = assert_devkit_equal(tracks, labels, seqmap)
    assert ours["classes"]["truck"]["AMOTA"] == 0.0 and ours["classes"]["truck"]["AMOTP"] == 2.0
    assert ours["classes"]["car"]["GT"] == 6  # frames 1 and 2 filled in
