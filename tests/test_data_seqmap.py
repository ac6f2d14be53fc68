"""Sequence-map conventions: the last column as the last frame (V2V4Real) or a frame count
(KITTI), their detection from the files, and that track / eval use only existing frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trackenv import cli
from trackenv.data.seqmap import detect_seqmap_last, read_seqmap_as, resolve_seqmap
from trackenv.data.v2v4real import (
    DataFormatError,
    DetectionTable,
    read_seqmap,
    read_tracking,
    write_detections,
)

V2V4REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "v2v4real"


def _write_map(path, lines):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{line}\n" for line in lines))
    return path


def _detections(n_frames, *, seed=0):
    """Three cars moving along x in every frame ``0..n_frames-1``."""
    rng = np.random.default_rng(seed)
    rows = [[f, 2, 0, 0, 0, 0, 0.8, 1.6, 1.9, 4.3, 10.0 * o + 0.5 * f + rng.normal(0, 0.05),
             -1.0, 6.0 + rng.normal(0, 0.05), 0.0, 0.0]
            for f in range(n_frames) for o in range(3)]
    v = np.asarray(rows, dtype=np.float64)
    return DetectionTable(v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6],
                          v[:, 6], v[:, 7:14], v[:, 14])


def test_count_convention_reads_the_frames_that_exist(tmp_path):
    path = _write_map(tmp_path / "evaluate_tracking.seqmap", ["0000 empty 000000 000154",
                                                              "0001 empty 000005 000010"])
    count = read_seqmap_as(path, "count")
    assert [(e.first, e.last, e.num_frames) for e in count] == [(0, 153, 154), (5, 14, 10)]
    assert read_seqmap_as(path, "inclusive") == read_seqmap(path)
    bad = _write_map(tmp_path / "zero.seqmap", ["0000 empty 000000 000003",
                                                "0001 empty 000000 000000"])
    with pytest.raises(DataFormatError, match=r"zero.seqmap:2: field 4.*\(0\)"):
        read_seqmap_as(bad, "count")
    with pytest.raises(ValueError, match="auto"):
        resolve_seqmap(path, "last", [])


def test_detection_from_the_files(tmp_path):
    path = _write_map(tmp_path / "map.txt", ["0000 empty 000000 000006",
                                             "0001 empty 000000 000004"])
    det = tmp_path / "det"
    write_detections(det / "0000.txt", _detections(6))  # frames 0..5: 6 frames, count
    write_detections(det / "0001.txt", _detections(4))
    assert detect_seqmap_last(path, [det]) == "count"
    write_detections(det / "0001.txt", _detections(5))  # a line at frame 4: only inclusive
    assert resolve_seqmap(path, "auto", [det])[1] == "inclusive"
    # from frame 3, N = 4: frames 3..4 (inclusive) or 3..6 (count); a line at 6: count
    later = _write_map(tmp_path / "later.txt", ["0000 empty 000003 000004"])
    write_detections(det / "0000.txt", _detections(7))
    assert detect_seqmap_last(later, [det]) == "count"
    both = _write_map(tmp_path / "both.txt", ["0000 empty 000003 000004",
                                              "0001 empty 000000 000004"])
    with pytest.raises(DataFormatError, match=r"both.txt: .*disagree.*sequence 0000 has a line"
                                              r" at frame 6"):
        detect_seqmap_last(both, [det])


@pytest.mark.skipif(not V2V4REAL.is_dir(), reason="V2V4Real files not available")
@pytest.mark.parametrize("split", ["train", "test"])
def test_v2v4real_maps_are_detected_inclusive(split):
    seqmap = V2V4REAL / "labels" / split / "seqmap.txt"
    assert detect_seqmap_last(seqmap, [V2V4REAL / "labels" / split]) == "inclusive"
    det = V2V4REAL / "detections" / "pointpillars" / split / "ego"
    assert detect_seqmap_last(seqmap, [det]) == "inclusive"


@pytest.fixture()
def kitti_layout(tmp_path):
    """Detections of frames 0..N-1 and a KITTI-style map whose last column is N."""
    det = tmp_path / "det"
    frames = {"0000": 12, "0001": 8}
    for name, n in frames.items():
        write_detections(det / f"{name}.txt", _detections(n, seed=len(name) + n))
    seqmap = _write_map(tmp_path / "evaluate_tracking.seqmap",
                        [f"{name} empty 000000 {n:06d}" for name, n in frames.items()])
    return tmp_path, det, seqmap, frames


def test_track_on_a_kitti_map_writes_no_frame_past_the_last(kitti_layout, capsys):
    root, det, seqmap, frames = kitti_layout
    base = ["track", "--detections", str(det), "--seqmap", str(seqmap), "--out"]
    assert cli.main(base + [str(root / "auto")]) == 0
    assert "read as count (detected)" in capsys.readouterr().out
    assert cli.main(base + [str(root / "count"), "--seqmap-last", "count"]) == 0
    assert cli.main(base + [str(root / "incl"), "--seqmap-last", "inclusive"]) == 0
    for name, n in frames.items():
        auto = read_tracking(root / "auto" / f"{name}.txt")
        assert auto.frame.max() == n - 1 and len(auto) > 0
        assert (root / "count" / f"{name}.txt").read_text() == \
            (root / "auto" / f"{name}.txt").read_text()
        # read inclusive, the map adds frame n: every confirmed track coasts into it
        incl = read_tracking(root / "incl" / f"{name}.txt")
        assert incl.frame.max() == n
        kept = incl.frame < n
        np.testing.assert_array_equal(incl.track_id[kept], auto.track_id)
        np.testing.assert_array_equal(incl.box3d[kept], auto.box3d)


def test_eval_on_a_kitti_map_evaluates_the_frames_that_exist(kitti_layout, capsys):
    root, det, seqmap, frames = kitti_layout
    labels = root / "labels"
    assert cli.main(["track", "--detections", str(det), "--seqmap", str(seqmap),
                     "--out", str(root / "trk")]) == 0
    for name in frames:  # the tracks as labels: every frame has a label line
        text = (root / "trk" / f"{name}.txt").read_text().splitlines()
        labels.mkdir(exist_ok=True)
        (labels / f"{name}.txt").write_text("".join(" ".join(t.split()[:17]) + "\n"
                                                    for t in text))
    capsys.readouterr()
    args = ["eval", "--tracks", str(root / "trk"), "--labels", str(labels), "--seqmap",
            str(seqmap)]
    assert cli.main(args) == 0
    assert "read as count (detected)" in capsys.readouterr().out
    phantom = root / "trk" / "0001.txt"  # a result line in frame 8, which does not exist
    phantom.write_text(phantom.read_text().replace("\n7 ", "\n8 ", 1))
    assert cli.main(args + ["--seqmap-last", "count"]) == 2
    assert "frame 8 outside the sequence map's 0..7" in capsys.readouterr().err
