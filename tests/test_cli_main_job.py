"""The README's main job: ``trackenv track`` on synthetic data tracks, evaluates and prints."""

from __future__ import annotations

import re

from trackenv import cli
from trackenv.data.synthetic import SynthConfig, generate, write_scenario
from trackenv.data.v2v4real import read_tracking


def _tiny(tmp_path):
    config = SynthConfig.default(sequences=1, frames=30)
    return write_scenario(generate(config, seed=3, split="test"), tmp_path / "data")


def test_track_synthetic_data_folder(tmp_path, capsys):
    data = _tiny(tmp_path)
    out = tmp_path / "tracks"
    assert cli.main(["track", "--data", str(data), "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "frames: 30"
    header = next(i for i, line in enumerate(lines) if line.split()[:1] == ["AMOTA"])
    assert lines[header + 1].split()[0] == "reference"
    assert lines[header + 2].split()[0] == "strict"
    # one table: every column ends at the same place in the header and both rows (after the
    # label column, which the header leaves blank)
    table = lines[header:header + 3]
    ends = [[m.end() for m in re.finditer(r"\S+", line)] for line in table]
    assert ends[0] == ends[1][1:] == ends[2][1:]
    amota = float(lines[header + 1].split()[1])
    assert 0.0 <= amota <= 100.0
    tracks = read_tracking(out / "0000.txt")
    assert len(tracks) > 0 and set(tracks.frame.tolist()) <= set(range(30))


def test_data_and_detections_are_exclusive(tmp_path, capsys):
    data = _tiny(tmp_path)
    code = cli.main(["track", "--data", str(data), "--detections", str(data), "--out",
                     str(tmp_path / "o")])
    assert code == 2
    assert "exclusive" in capsys.readouterr().err
