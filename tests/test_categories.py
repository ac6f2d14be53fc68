"""AB3DMOT's KITTI class presets: their settings, the 3D centre distance they use, and
``trackenv track --category`` over several classes (types kept apart, ids continuing)."""

from __future__ import annotations

import numpy as np
import pytest

from trackenv import association, cli, geometry
from trackenv.data.class_presets import (
    CATEGORIES,
    DETECTION_TYPE,
    category_config,
    check_categories,
)
from trackenv.data.v2v4real import (
    DetectionTable,
    SeqMapEntry,
    read_tracking,
    write_detections,
    write_seqmap,
)
from trackenv.tracker import TrackerConfig

# AB3DMOT's get_param for KITTI (PointRCNN): algorithm, metric, threshold, min_hits, max_age
AB3DMOT_KITTI = {
    "car": ("hungarian", "giou_3d", -0.2, 3, 2),
    "pedestrian": ("greedy", "giou_3d", -0.4, 1, 4),
    "cyclist": ("hungarian", "dist_3d", 2.0, 3, 4),
}


@pytest.mark.parametrize("category", CATEGORIES)
def test_presets_are_ab3dmots_kitti_settings(category):
    cfg = category_config(category)
    got = (cfg.algorithm, cfg.metric, cfg.threshold, cfg.min_hits, cfg.max_age)
    assert got == AB3DMOT_KITTI[category]
    base = TrackerConfig.preset("ab3dmot")
    assert (cfg.q_diag, cfg.p0_diag, cfg.r_diag, cfg.dtype, cfg.joseph) == \
        (base.q_diag, base.p0_diag, base.r_diag, base.dtype, base.joseph)
    assert cfg.metric in association.METRICS and cfg.algorithm in association.ALGORITHMS
    assert category_config(category, TrackerConfig.preset("dmstrack")).dtype == "float32"


def test_category_names_are_checked():
    assert check_categories(["Car", "cyclist"]) == ("car", "cyclist")
    with pytest.raises(ValueError, match="'truck'"):
        check_categories(["car", "truck"])
    with pytest.raises(ValueError, match="repeat"):
        check_categories(["car", "car"])


def _corners(box):
    """8 corners of an internal box (x, y, z, ry, l, w, h), KITTI camera convention."""
    x, y, z, ry, length, w, h = box
    c, s = np.cos(ry), np.sin(ry)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    local = np.array([[sx * length / 2, -sy * h, sz * w / 2]
                      for sx in (-1, 1) for sy in (0, 1) for sz in (-1, 1)])
    return local @ rot.T + [x, y, z]


def test_cyclist_distance_is_the_distance_of_the_corner_means():
    # AB3DMOT's dist3d: the distance between the means of the two boxes' 8 corners
    rng = np.random.default_rng(4)
    a = np.column_stack([rng.normal(0, 5, (6, 3)), rng.uniform(-3, 3, 6),
                         rng.uniform(0.5, 2, (6, 3))])
    b = a + rng.normal(0, 1, a.shape) * [1, 1, 1, 1, 0, 0, 0]
    want = [np.linalg.norm(_corners(p).mean(0) - _corners(q).mean(0))
            for p, q in zip(a, b, strict=True)]
    np.testing.assert_allclose(geometry.center_distance_3d(a, b), want, atol=1e-12)
    affinity = association.affinity(a, b, "dist_3d")
    np.testing.assert_allclose(affinity, -np.asarray(want), atol=1e-12)
    assert association.min_affinity("dist_3d", 2.0) == -2.0


def _mixed(n_frames):
    """Per frame two cars (type 2), two pedestrians (1) and one cyclist (3), moving."""
    rows = []
    for f in range(n_frames):
        for k, (kind, size) in enumerate([(2, (1.5, 1.8, 4.2)), (2, (1.5, 1.8, 4.2)),
                                          (1, (1.7, 0.6, 0.8)), (1, (1.7, 0.6, 0.8)),
                                          (3, (1.7, 0.6, 1.8))]):
            rows.append([f, kind, 0, 0, 50, 80, 0.9, *size, 6.0 * k + 0.2 * f, 1.6,
                         15.0 + 0.1 * f, 0.0, 0.0])
    v = np.asarray(rows, dtype=np.float64)
    return DetectionTable(v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6],
                          v[:, 6], v[:, 7:14], v[:, 14])


def test_track_categories_continue_ids_across_classes(tmp_path, capsys):
    det = tmp_path / "det"
    entries = [SeqMapEntry("0000", 0, 9), SeqMapEntry("0001", 0, 5)]
    for e in entries:
        write_detections(det / f"{e.name}.txt", _mixed(e.num_frames))
    write_seqmap(det / "seqmap.txt", entries)
    out = tmp_path / "out"
    assert cli.main(["track", "--detections", str(det), "--out", str(out),
                     "--category", "car", "pedestrian", "cyclist"]) == 0
    printed = capsys.readouterr().out
    names = {"car": "Car", "pedestrian": "Pedestrian", "cyclist": "Cyclist"}
    per_class = {"car": 2, "pedestrian": 2, "cyclist": 1}  # tracks per sequence
    next_id = 1
    for category in ("car", "pedestrian", "cyclist"):
        ids = []
        for e in entries:
            table = read_tracking(out / category / f"{e.name}.txt")
            assert set(table.type.tolist()) == {names[category]}
            ids += sorted(set(table.track_id.tolist()))
        created = per_class[category] * len(entries)
        assert ids == list(range(next_id, next_id + created))  # one global counter
        assert f"category {category}: {out / category}, ids from {next_id}" in printed
        next_id += created
    assert DETECTION_TYPE == {"car": 2, "pedestrian": 1, "cyclist": 3}


def test_category_placeholder_in_detection_folders(tmp_path):
    for name, kind in (("Car", 2), ("Cyclist", 3)):
        table = _mixed(6)
        write_detections(tmp_path / f"pointrcnn_{name}_val" / "0000.txt",
                         table.select(table.type == kind))
    seqmap = tmp_path / "map.txt"
    seqmap.write_text("0000 empty 000000 000006\n")
    out = tmp_path / "out"
    assert cli.main(["track", "--detections", str(tmp_path / "pointrcnn_{category}_val"),
                     "--seqmap", str(seqmap), "--out", str(out),
                     "--category", "car", "cyclist"]) == 0
    car = read_tracking(out / "car" / "0000.txt")
    cyc = read_tracking(out / "cyclist" / "0000.txt")
    assert set(car.type.tolist()) == {"Car"} and set(cyc.type.tolist()) == {"Cyclist"}
    assert car.frame.max() == 5  # the map's 6 is a frame count (detected)
    assert set(cyc.track_id.tolist()) == {3}
