"""The nuScenes tracking metrics (``trackenv.metrics.nuscenes``): hand-worked values, contracts
(ids are names, the range filter drops lines, a perfect tracker), the devkit's fallbacks, input
errors, ``evaluate(metrics=...)`` and ``trackenv eval --metric``. The equality with
nuscenes-devkit itself: ``test_metrics_nuscenes_devkit.py``."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from nusc_scenes import random_nusc_run, table

from trackenv import cli
from trackenv.data.v2v4real import SeqMapEntry, TrackTable, write_seqmap, write_tracking
from trackenv.metrics import (
    DEVKIT_CLASS_RANGE,
    METRIC_KEYS,
    NUSC_KEYS,
    NuscParams,
    evaluate,
    evaluate_nuscenes,
    to_json,
)

SEQ = [SeqMapEntry("0000", 0, 5)]


def _replace(t: TrackTable, **fields) -> TrackTable:
    return dataclasses.replace(t, **fields)


def _rows(t: TrackTable, keep: np.ndarray) -> TrackTable:
    return TrackTable(**{k: getattr(t, k)[keep] for k in TrackTable.__dataclass_fields__})


def test_hand_worked_class():
    """One car over 6 frames at (0, 5); track 5 finds it in frames 2, 3, track 6 in frame 5, each
    0.5 m off. 2 MATCHes of 6 boxes reach the recall points 0.1 .. 0.3308 (11 of 40), all at the
    one score; there MOTAR = 1 - (3 + 1 + 0 - (1 - 1/3) 6) / 2 = 1, MOTP 0.5 m."""
    gt = [(f, 1, "Car", (0.0, 1.0, 5.0), -1.0) for f in range(6)]
    trk = [(2, 5, "Car", (0.5, 1.0, 5.0), 0.7), (3, 5, "Car", (0.5, 1.0, 5.0), 0.7),
           (5, 6, "Car", (0.5, 1.0, 5.0), 0.7)]
    car = evaluate_nuscenes({"0000": table(trk)}, {"0000": table(gt)}, SEQ)["classes"]["car"]
    assert car["AMOTA"] == pytest.approx(11 / 40, abs=1e-15)
    assert car["AMOTP"] == pytest.approx((11 * 0.5 + 29 * 2.0) / 40, abs=1e-15)
    expected = {"MOTAR": 1.0, "MOTA": 1 - 4 / 6, "MOTP": 0.5, "Recall": 0.5, "GT": 6, "TP": 2,
                "FP": 0, "FN": 3, "IDS": 1, "FRAG": 1, "MT": 0, "ML": 0, "FAF": 0.0,
                "TID": 1.0, "LGD": 1.0}  # TID: 2 frames x 0.5 s; LGD: frames 0-1 missed
    assert {k: car[k] for k in expected} == pytest.approx(expected, abs=1e-15)
    assert car["best_threshold"] == 0.7 and len(car["per_threshold"]) == 40


def test_gaps_are_filled_in_with_the_devkits_weights():
    """Ground truth at x = 0 (frame 0) and x = 9 (frame 3): the devkit fills frame 1 in at
    ``(1 - r) 0 + r 9`` with ``r = (3 - 1) / 3``, x = 6 (not 3): a box at x = 6 matches."""
    gt = [(0, 1, "Car", (0.0, 1.0, 5.0), -1.0), (3, 1, "Car", (9.0, 1.0, 5.0), -1.0)]
    trk = [(1, 5, "Car", (6.0, 1.0, 5.0), 0.5)]
    car = evaluate_nuscenes({"0000": table(trk)}, {"0000": table(gt)}, SEQ)["classes"]["car"]
    assert (car["GT"], car["TP"], car["FP"], car["FN"]) == (4, 1, 0, 3)
    assert car["MOTP"] < 1e-6


def _perfect(labels: dict, rng) -> dict:
    """The labels as tracks, a score per (class, id)."""
    out = {}
    for name, t in labels.items():
        keys = np.char.add(np.asarray(t.type, dtype=str), t.track_id.astype(str))
        _, track = np.unique(keys, return_inverse=True)
        out[name] = _replace(t, score=rng.uniform(-1, 2, size=track.max() + 1)[track])
    return out


def test_a_perfect_tracker():
    _, labels, seqmap = random_nusc_run(0)
    result = evaluate_nuscenes(_perfect(labels, np.random.default_rng(0)), labels, seqmap)
    for name, c in result["classes"].items():
        if name == "bus":  # tracks only in the generated run: here no class at all
            continue
        assert c["AMOTA"] == pytest.approx(1.0, abs=1e-12) and c["MOTA"] == 1.0, name
        assert (c["IDS"], c["FRAG"], c["FP"], c["FN"], c["TID"], c["LGD"]) == (0, 0, 0, 0, 0, 0)
        assert c["TP"] == c["GT"] and c["Recall"] == 1.0 and c["ML"] == 0
        assert c["AMOTP"] < 1e-6 and c["MOTP"] < 1e-6


def test_ids_are_names():
    """Renaming the track ids (per sequence, one to one) changes nothing."""
    tracks, labels, seqmap = random_nusc_run(1)
    rng = np.random.default_rng(5)
    renamed = {}
    for name, t in tracks.items():
        uniq, inverse = np.unique(t.track_id, return_inverse=True)
        renamed[name] = _replace(t, track_id=rng.permutation(10 * uniq.size)[:uniq.size][inverse])
    same = [to_json(evaluate_nuscenes(x, labels, seqmap)) for x in (tracks, renamed)]
    assert same[0] == same[1]


def test_the_class_range_drops_the_lines_beyond_it():
    tracks, labels, seqmap = random_nusc_run(2)
    ranges = {"car": 8.0, "pedestrian": 6.5, "truck": 10.0, "bus": 9.0, "trailer": 7.0}

    def near(tables):
        out = {}
        for name, t in tables.items():
            limit = np.array([ranges[str(k).lower()] for k in t.type])
            out[name] = _rows(t, np.hypot(t.box3d[:, 3], t.box3d[:, 5]) < limit)
        return out

    cut = evaluate_nuscenes(tracks, labels, seqmap, NuscParams(class_range=ranges))
    dropped = evaluate_nuscenes(near(tracks), near(labels), seqmap)
    assert to_json(cut["classes"]) == to_json(dropped["classes"])
    assert cut["settings"]["class_range"] == ranges
    assert cut["classes"]["car"]["GT"] < evaluate_nuscenes(tracks, labels, seqmap)[
        "classes"]["car"]["GT"]


def test_sample_period_scales_tid_and_lgd_only():
    """(Not the devkit's 20 s of a class without tracks, trailer here.)"""
    tracks, labels, seqmap = random_nusc_run(0)
    half, tenth = (evaluate_nuscenes(tracks, labels, seqmap, NuscParams(sample_period=p))
                   for p in (0.5, 0.1))
    for name, c in half["classes"].items():
        for key in NUSC_KEYS:
            if key in ("TID", "LGD") and not math.isnan(c[key]) and name != "trailer":
                assert tenth["classes"][name][key] == pytest.approx(c[key] / 5, rel=1e-12)
            elif key not in ("TID", "LGD"):
                assert to_json(tenth["classes"][name][key]) == to_json(c[key])


def test_no_tracks_and_no_ground_truth_get_the_devkits_fallbacks():
    _, labels, seqmap = random_nusc_run(3)
    empty = {name: _rows(t, np.zeros(len(t), dtype=bool)) for name, t in labels.items()}
    result = evaluate_nuscenes(empty, labels, seqmap)
    for c in result["classes"].values():  # the devkit's metric_worst
        assert (c["AMOTA"], c["AMOTP"], c["MOTA"], c["MOTP"], c["FAF"], c["TID"]) == (
            0.0, 2.0, 0.0, 2.0, 500.0, 20.0)
        assert c["FN"] == c["GT"] > 0 and c["ML"] > 0 and math.isnan(c["FP"])
    assert result["mean"]["AMOTA"] == 0.0 and result["mean"]["IDS"] == 0.0  # nan-skipping sum
    none = evaluate_nuscenes(labels, empty, seqmap)  # tracks, but no ground truth
    assert all(math.isnan(c["AMOTA"]) for c in none["classes"].values())
    assert math.isnan(none["mean"]["AMOTA"]) and none["mean"]["FP"] == 0.0


def test_bad_inputs_are_one_line_errors():
    gt = {"0000": table([(0, -1, "Car", (0.0, 1.0, 5.0), -1.0)])}
    trk = {"0000": table([(0, 3, "Car", (0.0, 1.0, 5.0), 0.5)])}
    with pytest.raises(ValueError, match="labels box 0 .frame 0. has track id -1"):
        evaluate_nuscenes(trk, gt, SEQ)
    twice = {"0000": table([(1, 3, "Car", (0.0, 1.0, 5.0), 0.5)] * 2)}
    with pytest.raises(ValueError, match="tracks track 3 .car. has two boxes in frame 1"):
        evaluate_nuscenes(twice, trk, SEQ)
    with pytest.raises(ValueError, match="no range for class 'car'"):
        evaluate_nuscenes(trk, trk, SEQ, NuscParams(class_range={"truck": 50.0}))
    with pytest.raises(ValueError, match="dist_threshold must be > 0"):
        NuscParams(dist_threshold=0.0)
    with pytest.raises(ValueError, match="classes cannot hold DontCare"):
        NuscParams(classes=("Car", "DontCare"))
    with pytest.raises(ValueError, match="metrics must be distinct names"):
        evaluate(trk, trk, SEQ, metrics="kitti,motchallenge")


def test_evaluate_adds_the_nuscenes_fields_and_keeps_the_default():
    tracks, labels, seqmap = random_nusc_run(4)
    cars = {n: _rows(t, np.asarray(t.type) == "Car") for n, t in tracks.items()}
    default = evaluate(cars, labels, seqmap)
    both = evaluate(cars, labels, seqmap, metrics=("kitti", "nuscenes"))
    assert "nuscenes" not in default and set(both) == set(default) | {"nuscenes"}
    assert to_json({k: both[k] for k in default}) == to_json(default)
    alone = evaluate(cars, labels, seqmap, metrics="nuscenes")
    assert list(alone) == ["nuscenes"]
    assert to_json(alone["nuscenes"]) == to_json(evaluate_nuscenes(cars, labels, seqmap))


@pytest.fixture
def run_folders(tmp_path):
    tracks, labels, seqmap = random_nusc_run(5)
    for folder, tables, score in ((tmp_path / "tracks", tracks, True),
                                  (tmp_path / "labels", labels, False)):
        for name, t in tables.items():
            write_tracking(folder / f"{name}.txt", t, with_score=score)
    write_seqmap(tmp_path / "labels" / "seqmap.txt", seqmap)
    return tmp_path / "tracks", tmp_path / "labels"


def test_eval_metric_nuscenes(run_folders, tmp_path, capsys):
    tracks, labels = run_folders
    args = ["eval", "--tracks", str(tracks), "--labels", str(labels)]
    assert cli.main(args) == 0
    default = capsys.readouterr().out
    assert cli.main(args + ["--metric", "kitti"]) == 0
    assert capsys.readouterr().out == default  # the default is the KITTI set, unchanged
    out = tmp_path / "m.json"
    assert cli.main(args + ["--metric", "nuscenes", "--json", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].startswith("nuScenes tracking metrics: AMOTA, MOTAR, MOTA, Recall in %")
    assert printed[1].split()[:4] == ["class", "AMOTA", "AMOTP", "MOTAR"]
    assert [line.split()[0] for line in printed[2:8]] == [
        "bus", "car", "pedestrian", "trailer", "truck", "mean"]
    result = json.loads(out.read_text())
    assert list(result) == ["format", "nuscenes"]  # eval's marker, then the nuScenes set alone
    car = result["nuscenes"]["classes"]["car"]
    assert printed[3].split()[1] == f"{100 * car['AMOTA']:.2f}"
    assert result["nuscenes"]["classes"]["bus"]["AMOTA"] is None  # nan: no ground truth
    assert cli.main(args + ["--metric", "kitti,nuscenes", "--json", "-"]) == 0
    both = json.loads(capsys.readouterr().out)
    assert set(both) == set(METRIC_KEYS) | {"format", "protocol", "nuscenes"}
    assert both["nuscenes"] == result["nuscenes"]


def test_eval_nuscenes_range(run_folders, capsys):
    """``--nuscenes-range``: the devkit's class ranges; a class it has no range for is an error."""
    tracks, labels = run_folders
    args = ["eval", "--tracks", str(tracks), "--labels", str(labels), "--metric", "nuscenes",
            "--json", "-"]
    assert cli.main(args + ["--nuscenes-range"]) == 0
    settings = json.loads(capsys.readouterr().out)["nuscenes"]["settings"]
    assert settings["class_range"] == dict(DEVKIT_CLASS_RANGE)
    frame = (labels / "0000.txt").read_text().split()[0]
    with open(labels / "0000.txt", "a", encoding="utf-8") as fh:
        fh.write(f"{frame} 77 Cyclist 0 0 0 0 0 0 0 1.7 0.6 1.8 3.0 1.0 4.0 0.0\n")
    assert cli.main(args + ["--nuscenes-range"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no range for class 'cyclist'" in err and len(err.splitlines()) == 1


def test_eval_metric_errors(run_folders, capsys):
    tracks, labels = run_folders
    args = ["eval", "--tracks", str(tracks), "--labels", str(labels)]
    assert cli.main(args + ["--metric", "nusc"]) == 2
    err = capsys.readouterr().err.strip()
    assert "metrics must be distinct names" in err and len(err.splitlines()) == 1
    line = (tracks / "0000.txt").read_text().splitlines()[0].split()
    line[1], line[2] = "-1", "Bus"
    with open(tracks / "0000.txt", "a", encoding="utf-8") as fh:
        fh.write(" ".join(line) + "\n")
    assert cli.main(args) == 0  # a Bus without an id: not a car, the KITTI set skips it
    capsys.readouterr()
    assert cli.main(args + ["--metric", "nuscenes"]) == 2
    err = capsys.readouterr().err.strip()
    assert "0000.txt" in err and "track id >= 0 (-1)" in err and len(err.splitlines()) == 1
