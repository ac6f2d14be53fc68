"""Readers and writers of the V2V4Real / KITTI tracking files (``trackenv.data.v2v4real``).

Every malformed input is a :class:`DataFormatError` whose one-line message names the file, the
line and the offending value.
"""

from __future__ import annotations

import numpy as np
import pytest

from trackenv.data.v2v4real import (
    DataFormatError,
    DetectionTable,
    SeqMapEntry,
    check_frames_in_range,
    load_detection_folders,
    load_label_folder,
    read_detections,
    read_seqmap,
    read_tracking,
    write_detections,
    write_seqmap,
    write_tracking,
)
from trackenv.metrics import load_track_folder

LABEL = "0 1 Car 0 0 0 0 0 0 0 1.5 2.0 4.0 -20.5 -0.9 -0.1 0.02"
RESULT = LABEL + " 0.75"
DETECTION = "0,2,0,0,0,0,0.58,1.69,2.03,4.13,-20.65,-1.19,-0.14,0.02,0.0"


def write(path, *lines):
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    return path


def raises_at(path, line, value, func, *args, **kw):
    """``func`` raises a one-line DataFormatError naming ``path:line`` and ``value``."""
    with pytest.raises(DataFormatError) as info:
        func(path, *args, **kw)
    message = str(info.value)
    assert f"{path}:{line}" in message and value in message and "\n" not in message
    assert info.value.line == line
    return message


def test_read_tracking_fields(tmp_path):
    t = read_tracking(write(tmp_path / "a.txt", RESULT, "", RESULT.replace("0 1 Car", "3 2 Van")))
    assert len(t) == 2
    np.testing.assert_array_equal(t.frame, [0, 3])
    np.testing.assert_array_equal(t.track_id, [1, 2])
    assert list(t.type) == ["Car", "Van"]
    np.testing.assert_allclose(t.box3d[0], [1.5, 2.0, 4.0, -20.5, -0.9, -0.1, 0.02])
    np.testing.assert_allclose(t.score, [0.75, 0.75])
    labels = read_tracking(write(tmp_path / "b.txt", LABEL))
    np.testing.assert_allclose(labels.score, [-1.0])  # 17 fields: no score


@pytest.mark.parametrize("line, value", [
    (" ".join(LABEL.split()[:16]), "got 16"),
    (RESULT + " 1", "got 19"),
])
def test_field_count(tmp_path, line, value):
    raises_at(write(tmp_path / "a.txt", RESULT, line), 2, value, read_tracking)


@pytest.mark.parametrize("token, problem", [("abc", "not a number"), ("nan", "not finite"),
                                            ("inf", "not finite"), ("-inf", "not finite")])
def test_bad_numbers(tmp_path, token, problem):
    fields = RESULT.split()
    fields[13] = token
    msg = raises_at(write(tmp_path / "a.txt", " ".join(fields)), 1, repr(token), read_tracking)
    assert problem in msg and "field 14" in msg


def test_bad_frame_and_id(tmp_path):
    raises_at(write(tmp_path / "a.txt", "1.5" + RESULT[1:]), 1, "'1.5'", read_tracking)
    raises_at(write(tmp_path / "b.txt", "-1" + RESULT[1:]), 1, "'-1'", read_tracking)
    raises_at(write(tmp_path / "c.txt", RESULT.replace("0 1 Car", "0 -2 Car")), 1, "'-2'",
              read_tracking)


def test_duplicate_frame_and_id(tmp_path):
    path = write(tmp_path / "a.txt", RESULT, RESULT.replace("0 1 Car", "0 2 Car"), RESULT)
    msg = raises_at(path, 3, "(0, 1)", read_tracking)
    assert "first on line 1" in msg


def test_non_positive_size(tmp_path):
    raises_at(write(tmp_path / "a.txt", RESULT.replace(" 2.0 4.0", " 0.0 4.0")), 1, "0.0",
              read_tracking)


def test_kitti_dontcare_lines_need_no_3d_box(tmp_path):
    dontcare = "0 -1 DontCare -1 -1 -10 219.31 188.49 245.5 218.56 -1000 -1000 -1000 -10 -1 -1 -1"
    t = read_tracking(write(tmp_path / "a.txt", LABEL, dontcare, dontcare), allow_score=False)
    assert list(t.type) == ["Car", "DontCare", "DontCare"]  # DontCare may repeat id -1


def test_labels_have_no_score(tmp_path):
    raises_at(write(tmp_path / "a.txt", RESULT), 1, "got 18", read_tracking, allow_score=False)


def test_empty_file_is_an_empty_table(tmp_path):
    t = read_tracking(write(tmp_path / "a.txt"))
    assert len(t) == 0 and t.box3d.shape == (0, 7) and t.box2d.shape == (0, 4)


def test_tracking_round_trip(tmp_path):
    t = read_tracking(write(tmp_path / "a.txt", RESULT, RESULT.replace("0 1 Car", "4 9 Car")))
    write_tracking(tmp_path / "b.txt", t)
    back = read_tracking(tmp_path / "b.txt")
    for field in ("frame", "track_id", "box3d", "score", "box2d"):
        np.testing.assert_allclose(getattr(back, field), getattr(t, field), atol=1e-6)


def test_detections(tmp_path):
    d = read_detections(write(tmp_path / "d.txt", DETECTION))
    assert len(d) == 1 and d.type[0] == 2 and d.score[0] == pytest.approx(0.58)
    raises_at(write(tmp_path / "e.txt", DETECTION, DETECTION[:-4]), 2, "got 14", read_detections)
    raises_at(write(tmp_path / "f.txt", DETECTION.replace("0.58", "nan")), 1, "'nan'",
              read_detections)
    write_detections(tmp_path / "g.txt", d)
    back = read_detections(tmp_path / "g.txt")
    assert isinstance(back, DetectionTable)
    np.testing.assert_allclose(back.box3d, d.box3d, atol=1e-6)


def test_seqmap(tmp_path):
    entries = read_seqmap(write(tmp_path / "s.txt", "0000 empty 000000 000146",
                                "0001 empty 000000 000113"))
    assert entries == [SeqMapEntry("0000", 0, 146), SeqMapEntry("0001", 0, 113)]
    assert entries[0].num_frames == 147  # last - first + 1
    raises_at(write(tmp_path / "a.txt", "0000 empty 0"), 1, "got 3", read_seqmap)
    raises_at(write(tmp_path / "b.txt", "0000 empty 5 3"), 1, "last frame 3", read_seqmap)
    raises_at(write(tmp_path / "c.txt", "0000 empty 0 3", "0000 empty 0 3"), 2, "'0000'",
              read_seqmap)
    raises_at(write(tmp_path / "d.txt", "0000 empty 0 x"), 1, "'x'", read_seqmap)
    with pytest.raises(DataFormatError, match="empty"):
        read_seqmap(write(tmp_path / "e.txt"))
    write_seqmap(tmp_path / "f.txt", entries)
    assert read_seqmap(tmp_path / "f.txt") == entries


def test_missing_sequence_against_the_seqmap(tmp_path):
    seqmap = [SeqMapEntry("0000", 0, 3), SeqMapEntry("0001", 0, 3)]
    write(tmp_path / "0000.txt", LABEL)
    for load in (load_label_folder, load_track_folder):
        with pytest.raises(DataFormatError) as info:
            load(tmp_path, seqmap)
        assert str(tmp_path / "0001.txt") in str(info.value) and "0001" in str(info.value)
    detections = tmp_path / "det"
    detections.mkdir()
    write(detections / "0000.txt", DETECTION)
    with pytest.raises(DataFormatError, match="0001.txt"):
        load_detection_folders([detections], seqmap)


def test_frames_outside_the_seqmap(tmp_path):
    path = write(tmp_path / "0000.txt", LABEL.replace("0 1 Car", "9 1 Car"))
    with pytest.raises(DataFormatError, match=r"frame 9 outside the sequence map's 0\.\.3"):
        load_label_folder(tmp_path, [SeqMapEntry("0000", 0, 3)])
    with pytest.raises(DataFormatError, match="frame 9"):
        check_frames_in_range(path, np.array([0, 9]), SeqMapEntry("0000", 0, 3))


def test_result_box_without_track_id(tmp_path):
    write(tmp_path / "0000.txt", RESULT, RESULT.replace("0 1 Car", "1 -1 Car"))
    with pytest.raises(DataFormatError) as info:
        load_track_folder(tmp_path, [SeqMapEntry("0000", 0, 3)])
    assert f"{tmp_path / '0000.txt'}:2" in str(info.value) and "(-1)" in str(info.value)


def test_real_labels(v2v4real):
    seqmap = read_seqmap(v2v4real / "labels" / "test" / "seqmap.txt")
    labels = load_label_folder(v2v4real / "labels" / "test", seqmap)
    assert len(seqmap) == 9 and sum(e.num_frames for e in seqmap) == 1993
    assert sum(len(t) for t in labels.values()) == 31419
    assert all(set(t.type) == {"Car"} for t in labels.values())


def test_bulk_and_line_by_line_parsers_agree(v2v4real, monkeypatch):
    """The bulk fast path and the validating line-by-line parser read the same tables."""
    import trackenv.data.v2v4real as io

    tracks = sorted((v2v4real / "reference" / "tracks" / "cobevt_ab3dmot").glob("0*.txt"))[:2]
    dets = sorted((v2v4real / "detections" / "pointpillars" / "test" / "1").glob("0*.txt"))[:2]
    fast = [read_tracking(p) for p in tracks] + [read_detections(p) for p in dets]
    monkeypatch.setattr(io, "_fast_tracking", lambda *a, **k: None)
    monkeypatch.setattr(io, "_fast_numeric", lambda *a, **k: None)
    slow = [read_tracking(p) for p in tracks] + [read_detections(p) for p in dets]
    for a, b in zip(fast, slow, strict=True):
        for name in a.__dataclass_fields__:
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), name
