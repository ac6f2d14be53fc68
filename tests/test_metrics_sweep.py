"""The recall sweep and the full evaluation against the published pipeline's outputs.

Golden data: ``../shared/data/v2v4real/reference`` (tracks of three runs and the metrics the
unmodified reference script printed under Python 3.12, which averages the track scores once).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from trackenv.data.v2v4real import load_label_folder, read_seqmap
from trackenv.metrics import (
    EXTRA_KEYS,
    PUBLISHED_KEYS,
    evaluate,
    load_track_folder,
    recall_thresholds,
)

RUNS = ("cobevt_ab3dmot", "late_fusion_ab3dmot", "multisensor_constant_cov")
SIX_DECIMALS = ("best_threshold", "best_recall_level", "threshold", "recall_level")

# docs/evaluation-spec.md, protocol strict: AMOTA, sAMOTA, MOTA, MT, ML in percent
STRICT = {
    "cobevt_ab3dmot": ("34.44", "80.92", "66.37", "55.40", "20.62"),
    "late_fusion_ab3dmot": ("33.91", "78.65", "65.47", "53.24", "22.30"),
    "multisensor_constant_cov": ("34.43", "79.19", "62.47", "56.59", "29.98"),
}


def test_recall_thresholds_by_hand():
    # 8 GT, 4 recall steps of 1/4: levels 0 (dropped), 1/4, 1/2, 3/4, 1
    scores = np.array([0.1, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2])
    thresholds, recalls = recall_thresholds(scores, 8, num_sample_points=5)
    assert thresholds == [0.7, 0.5, 0.3, 0.1]
    assert recalls == [0.25, 0.5, 0.75, 1.0]


def test_unreachable_levels_are_absent_and_the_lowest_score_comes_last():
    thresholds, recalls = recall_thresholds(np.array([0.9, 0.8, 0.7, 0.6]), 8,
                                            num_sample_points=5)
    assert thresholds == [0.8, 0.6] and recalls == [0.25, 0.5]
    assert recall_thresholds(np.array([0.9]), 3) == ([], [])


@pytest.fixture(scope="module")
def golden(v2v4real):
    reference = v2v4real / "reference"
    seqmap = read_seqmap(v2v4real / "labels" / "test" / "seqmap.txt")
    labels = load_label_folder(v2v4real / "labels" / "test", seqmap)
    expected = json.loads((reference / "metrics.json").read_text())
    results = {}
    for name in RUNS:
        tracks = load_track_folder(reference / "tracks" / name, seqmap)
        results[name] = {p: evaluate(tracks, labels, seqmap, protocol=p)
                         for p in ("reference", "strict")}
    return expected, results


def _same(key, ours, printed) -> bool:
    if isinstance(printed, int) and not isinstance(printed, bool):
        return isinstance(ours, int) and ours == printed
    digits = 6 if key in SIX_DECIMALS else 4
    return f"{ours:.{digits}f}" == f"{printed:.{digits}f}"


@pytest.mark.parametrize("name", RUNS)
def test_reference_protocol_equals_the_published_script(golden, name):
    expected, results = golden
    want = {k: v for k, v in expected[name]["py312"].items() if k != "_meta"}
    got = results[name]["reference"]
    assert set(got) == set(want) | {"protocol"} | set(EXTRA_KEYS)
    assert set(want) == set(PUBLISHED_KEYS)
    wrong = [(k, got[k], v) for k, v in want.items()
             if k != "per_threshold" and not _same(k, got[k], v)]
    assert not wrong
    assert len(got["per_threshold"]) == len(want["per_threshold"]) == want["num_recall_points"]
    for i, (ours, printed) in enumerate(zip(got["per_threshold"], want["per_threshold"],
                                            strict=True)):
        assert set(ours) == set(printed)
        wrong = [(k, ours[k], v) for k, v in printed.items() if not _same(k, ours[k], v)]
        assert not wrong, f"threshold {i}"


@pytest.mark.parametrize("name", RUNS)
def test_strict_protocol_equals_the_spec_table(golden, name):
    _, results = golden
    r = results[name]["strict"]
    got = tuple(f"{100 * r[k]:.2f}" for k in ("AMOTA", "sAMOTA", "MOTA", "MT", "ML"))
    assert got == STRICT[name]
    assert r["protocol"] == "strict" and r["iTR"] == 0  # no 2D boxes: nothing is ignored


@pytest.mark.parametrize("name", RUNS)
def test_protocols_share_the_matching(golden, name):
    _, results = golden
    ref, strict = results[name]["reference"], results[name]["strict"]
    # same TP scores, hence the same recall levels and AMOTP; strict only adds false positives
    assert ref["AMOTP"] == strict["AMOTP"]
    assert [p["threshold"] for p in ref["per_threshold"]] == [
        p["threshold"] for p in strict["per_threshold"]]
    for a, b in zip(ref["per_threshold"], strict["per_threshold"], strict=True):
        assert a["TP"] == b["TP"] and a["FN"] == b["FN"] and b["FP"] >= a["FP"]
