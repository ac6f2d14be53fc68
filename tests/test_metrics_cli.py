"""``trackenv eval`` and the report helpers (``trackenv.metrics.report``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trackenv import cli
from trackenv.data.v2v4real import SeqMapEntry, TrackTable, write_seqmap, write_tracking
from trackenv.metrics import METRIC_KEYS, format_table, to_json

H, W, L = 1.5, 2.0, 4.0


def table(frames, ids, xs, score=None) -> TrackTable:
    n = len(frames)
    return TrackTable(
        frame=np.array(frames, dtype=np.int64), track_id=np.array(ids, dtype=np.int64),
        type=np.array(["Car"] * n, dtype=object), truncation=np.zeros(n), occlusion=np.zeros(n),
        alpha=np.zeros(n), box2d=np.zeros((n, 4)),
        box3d=np.array([[H, W, L, x, 0.0, 0.0, 0.0] for x in xs]).reshape(n, 7),
        score=np.full(n, -1.0 if score is None else score),
    )


@pytest.fixture
def folders(tmp_path):
    """Two sequences: GT cars 1 (x=0) and 2 (x=20); the tracker follows both, one id switch."""
    labels, tracks = tmp_path / "labels", tmp_path / "tracks"
    write_seqmap(labels / "seqmap.txt", [SeqMapEntry("0000", 0, 3), SeqMapEntry("0001", 0, 1)])
    for name, n in (("0000", 4), ("0001", 2)):
        frames = list(range(n)) * 2
        write_tracking(labels / f"{name}.txt", table(frames, [1] * n + [2] * n,
                                                     [0.0] * n + [20.0] * n), with_score=False)
    write_tracking(tracks / "0000.txt", table(list(range(4)) * 2, [5, 5, 6, 6] + [7] * 4,
                                              [0.0] * 4 + [20.0] * 4, score=0.9))
    write_tracking(tracks / "0001.txt", table([0, 1], [5, 5], [0.0, 0.0], score=0.9))
    return tracks, labels


def test_eval_prints_table_and_writes_json(folders, tmp_path, capsys):
    tracks, labels = folders
    out = tmp_path / "out" / "m.json"
    assert cli.main(["eval", "--tracks", str(tracks), "--labels", str(labels),
                     "--json", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].split() == ["AMOTA", "AMOTP", "sAMOTA", "MOTA", "MOTP", "IDS", "FRAG",
                                  "MT", "ML", "FP", "FN", "IDF1", "IDP", "IDR", "HOTA", "DetA",
                                  "AssA", "LocA"]
    assert printed[1].split()[0] == "reference"
    result = json.loads(out.read_text())
    assert set(result) == set(METRIC_KEYS) | {"protocol", "format"}
    assert result["format"] == "trackenv.eval/1"  # eval's marker: the file may be replaced
    # 12 GT boxes, 10 found (car 2 of sequence 0001 is missed), one id switch
    assert (result["GT"], result["TP"], result["FN"], result["FP"], result["IDS"]) == (
        12, 10, 2, 0, 1)
    # identity: car 1 of 0000 as ids 5 and 6 (IDTP 2 of 4), the rest one id each
    assert (result["IDTP"], result["IDFN"], result["IDFP"]) == (8, 4, 2)
    assert result["IDF1"] == 8 / (8 + 0.5 * 2 + 0.5 * 4)
    assert result["MOTA"] == pytest.approx(1 - 3 / 12)
    assert isinstance(result["TP"], int) and isinstance(result["MOTA"], float)
    assert printed[1].split()[4] == f"{100 * result['MOTA']:.2f}"


def test_eval_strict_and_explicit_seqmap(folders, tmp_path, capsys):
    tracks, labels = folders
    seqmap = tmp_path / "one.txt"
    write_seqmap(seqmap, [SeqMapEntry("0001", 0, 1)])
    out = tmp_path / "s.json"
    assert cli.main(["eval", "--tracks", str(tracks), "--labels", str(labels), "--seqmap",
                     str(seqmap), "--protocol", "strict", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["protocol"] == "strict" and result["GT"] == 4 and result["TP"] == 2
    assert capsys.readouterr().out.splitlines()[1].startswith("strict")


def test_bad_value_is_a_one_line_error(folders, capsys):
    tracks, labels = folders
    path = tracks / "0001.txt"
    lines = path.read_text().splitlines()
    fields = lines[1].split()
    fields[13] = "north"
    path.write_text(lines[0] + "\n" + " ".join(fields) + "\n")
    assert cli.main(["eval", "--tracks", str(tracks), "--labels", str(labels)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{path}:2" in err and "'north'" in err


def test_missing_sequence_is_a_one_line_error(folders, capsys):
    tracks, labels = folders
    (tracks / "0001.txt").unlink()
    assert cli.main(["eval", "--tracks", str(tracks), "--labels", str(labels)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(tracks / "0001.txt") in err


def test_console_script(folders, tmp_path):
    tracks, labels = folders
    script = Path(sys.executable).parent / "trackenv"
    ok = subprocess.run([str(script), "eval", "--tracks", str(tracks), "--labels", str(labels)],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and ok.stdout.splitlines()[1].startswith("reference")
    (tracks / "0000.txt").write_text("0 1 Car 0 0\n")
    bad = subprocess.run([str(script), "eval", "--tracks", str(tracks), "--labels", str(labels)],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert f"{tracks / '0000.txt'}:1" in bad.stderr and "got 5" in bad.stderr


def test_format_table_rows_and_percentages():
    row = {k: 0.5 for k in ("AMOTA", "AMOTP", "sAMOTA", "MOTA", "MOTP", "MT", "ML", "IDF1",
                            "IDP", "IDR", "HOTA", "DetA", "AssA", "LocA")}
    row.update(IDS=3, FRAG=4, FP=5, FN=6)
    text = format_table({"ours": row, "theirs": {**row, "MOTA": -math.inf}})
    lines = text.splitlines()
    assert lines[1].split() == ["ours", "50.00", "50.00", "50.00", "50.00", "50.00", "3", "4",
                                "50.00", "50.00", "5", "6"] + ["50.00"] * 7
    assert lines[2].split()[4] == "n/a"


def test_to_json_plain_types():
    data = to_json({"MOTA": -math.inf, "TP": np.int64(3), "x": np.float64(0.25),
                    "per_threshold": [{"FP": np.int64(1)}], "protocol": "strict"})
    assert data == {"MOTA": None, "TP": 3, "x": 0.25, "per_threshold": [{"FP": 1}],
                    "protocol": "strict"}
    assert type(data["TP"]) is int
    json.dumps(data, allow_nan=False)
