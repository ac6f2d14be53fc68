"""Issue 29, nuScenes as AB3DMOT runs it: the dataset conventions (class tables, names written),
the per-class presets of both nuScenes detectors (pinned here as data: AB3DMOT's get_param),
``trackenv track --dataset nuscenes --category ...`` on a generated nuScenes-format set (seven
classes, type ids 1..7, 4x4 pose matrices), ids chained across classes, and the one rule between
``--config`` and ``--category``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from trackenv import cli
from trackenv.data.class_presets import (
    CLASS_ORDER,
    DETECTORS,
    category_config,
    check_categories,
    check_detector,
)
from trackenv.data.poses import load_pose_folder, write_pose_matrices
from trackenv.data.v2v4real import (
    DataFormatError,
    DetectionTable,
    SeqMapEntry,
    read_detections,
    read_tracking,
    write_detections,
    write_seqmap,
    write_tracking,
)
from trackenv.envs.tracking_runs import track_sequences
from trackenv.geometry.ego_motion import relative_motion
from trackenv.tracker import TrackerConfig

# AB3DMOT AB3DMOT_libs/model.py get_param: (algorithm, metric, threshold, min_hits, max_age)
AB3DMOT_NUSCENES = {
    "centerpoint": {
        "car": ("greedy", "giou_3d", -0.4, 1, 2), "pedestrian": ("greedy", "giou_3d", -0.5, 1, 2),
        "truck": ("greedy", "giou_3d", -0.4, 1, 2), "trailer": ("greedy", "giou_3d", -0.3, 3, 2),
        "bus": ("greedy", "giou_3d", -0.4, 1, 2), "motorcycle": ("greedy", "giou_3d", -0.7, 3, 2),
        "bicycle": ("greedy", "dist_3d", 6.0, 3, 2)},
    "megvii": {
        "car": ("greedy", "giou_3d", -0.5, 1, 2), "pedestrian": ("greedy", "dist_3d", 2.0, 1, 2),
        "truck": ("greedy", "giou_3d", -0.2, 1, 2), "trailer": ("greedy", "giou_3d", -0.2, 3, 2),
        "bus": ("greedy", "giou_3d", -0.2, 1, 2), "motorcycle": ("greedy", "giou_3d", -0.8, 3, 2),
        "bicycle": ("greedy", "giou_3d", -0.6, 3, 2)},
}
AB3DMOT_KITTI = {  # pointrcnn and pvrcnn
    "car": ("hungarian", "giou_3d", -0.2, 3, 2), "pedestrian": ("greedy", "giou_3d", -0.4, 1, 4),
    "cyclist": ("hungarian", "dist_3d", 2.0, 3, 4)}
# AB3DMOT_libs/utils.py det_id2str (nuScenes) and configs/nuScenes.yml cat_list (the id order)
NUSCENES_TYPES = {1: "Pedestrian", 2: "Car", 3: "Bicycle", 4: "Motorcycle", 5: "Bus",
                  6: "Trailer", 7: "Truck"}
NUSCENES_ORDER = ("car", "pedestrian", "bicycle", "motorcycle", "bus", "trailer", "truck")
SIZES = {1: (1.7, 0.7, 0.8), 2: (1.6, 1.9, 4.5), 3: (1.3, 0.6, 1.8), 4: (1.4, 0.8, 2.1),
         5: (3.3, 2.9, 11.0), 6: (3.8, 2.9, 12.0), 7: (2.9, 2.5, 7.0)}  # h, w, l per type


def _fields(cfg: TrackerConfig):
    return (cfg.algorithm, cfg.metric, cfg.threshold, cfg.min_hits, cfg.max_age)


@pytest.mark.parametrize("detector", ["centerpoint", "megvii"])
def test_nuscenes_presets_are_ab3dmots(detector):
    base = TrackerConfig.preset("ab3dmot")
    for category, want in AB3DMOT_NUSCENES[detector].items():
        cfg = category_config(category, dataset="nuscenes", detector=detector)
        assert _fields(cfg) == want
        assert (cfg.q_diag, cfg.p0_diag, cfg.r_diag, cfg.dtype, cfg.joseph, cfg.first_id) == (
            base.q_diag, base.p0_diag, base.r_diag, base.dtype, base.joseph, base.first_id)
    assert CLASS_ORDER["nuscenes"] == NUSCENES_ORDER
    assert set(AB3DMOT_NUSCENES[detector]) == set(NUSCENES_ORDER)


def test_kitti_presets_and_the_dataset_options():
    for detector in ("pointrcnn", "pvrcnn"):
        for category, want in AB3DMOT_KITTI.items():
            assert _fields(category_config(category, detector=detector)) == want
    assert DETECTORS == {"kitti": ("pointrcnn", "pvrcnn"), "nuscenes": ("centerpoint", "megvii")}
    assert check_detector(None, "kitti") == "pointrcnn"
    with pytest.raises(ValueError, match="detector must be one of"):
        check_detector(None, "nuscenes")  # two tables: no default
    assert check_categories(["all"], "nuscenes") == NUSCENES_ORDER
    with pytest.raises(ValueError, match="'cyclist'"):
        check_categories(["cyclist"], "nuscenes")  # nuScenes says bicycle


def _scene(rng, n_frames: int) -> DetectionTable:
    """Two objects of each of the 7 nuScenes types, moving, each detected with probability 0.85,
    0.15 m noise, CenterPoint-like scores; KITTI camera axes (x right, y down, z forward)."""
    rows = []
    for f in range(n_frames):
        for kind in range(1, 8):
            h, w, length = SIZES[kind]
            for k in range(2):
                if rng.random() > 0.85:
                    continue
                x = -30.0 + 9.0 * kind + 4.0 * k + 0.3 * f + rng.normal(0, 0.15)
                z = 12.0 + 15.0 * k + 0.2 * kind + rng.normal(0, 0.15)
                ry = -0.0 if kind == 2 and k == 0 else 0.1 * kind  # a car with ry = -0
                rows.append([f, kind, 0, 0, 50, 80, rng.uniform(0.1, 0.95), h, w, length, x,
                             1.6, z, ry, -10.0])
    v = np.asarray(rows, dtype=np.float64)
    return DetectionTable(v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6],
                          v[:, 6], v[:, 7:14], v[:, 14])


@pytest.fixture(scope="module")
def nuscenes_set(tmp_path_factory):
    """``detection/centerpoint_{category}_val/scene-NNNN.txt`` (AB3DMOT's per-class folders),
    a frame-count map, ego poses as 4x4 matrices (one scene in AB3DMOT's JSON, one as text)."""
    root = tmp_path_factory.mktemp("nuscenes")
    rng = np.random.default_rng(7)
    entries = [SeqMapEntry("scene-0003", 0, 24), SeqMapEntry("scene-0012", 0, 19)]
    (root / "seqmap.txt").write_text("".join(f"{e.name} empty 000000 {e.num_frames:06d}\n"
                                             for e in entries))
    for i, e in enumerate(entries):
        table = _scene(rng, e.num_frames)
        for kind, name in NUSCENES_TYPES.items():
            write_detections(root / "detection" / f"centerpoint_{name}_val" / f"{e.name}.txt",
                             table.select(table.type == kind))
        write_detections(root / "detection" / "centerpoint_all_val" / f"{e.name}.txt", table)
        t = np.arange(e.num_frames, dtype=np.float64)
        poses = np.stack([0.5 * t, 0 * t, 1.2 * t, 0.01 * t], -1)  # receiver driving, turning
        suffix = ".json" if i == 0 else ".txt"
        write_pose_matrices(root / "oxts" / f"{e.name}{suffix}", poses, "kitti")
    return root, entries


def _reference(root, entries, detector, category, first_id, folder=None):
    """The class run with the settings of this file's table (not the code's)."""
    kind = next(t for t, n in NUSCENES_TYPES.items() if n.lower() == category)
    cfg = TrackerConfig.preset("ab3dmot", first_id=first_id, **dict(zip(
        ("algorithm", "metric", "threshold", "min_hits", "max_age"),
        AB3DMOT_NUSCENES[detector][category], strict=True)))
    ego = {k: relative_motion(p, "kitti")
           for k, p in load_pose_folder(root / "oxts", entries, "kitti").items()}
    folder = folder or root / "detection" / f"centerpoint_{NUSCENES_TYPES[kind]}_val"
    return track_sequences([folder], entries, cfg, types=[kind], ego=ego, type_names=NUSCENES_TYPES)


def test_nuscenes_classes_tracked_with_their_presets_ids_chained(nuscenes_set, tmp_path, capsys):
    root, entries = nuscenes_set
    out = tmp_path / "out"
    assert cli.main(["track", "--dataset", "nuscenes", "--detector", "centerpoint",
                     "--detections", str(root / "detection" / "centerpoint_{category}_val"),
                     "--seqmap", str(root / "seqmap.txt"), "--category", "all",
                     "--poses", str(root / "oxts"), "--axes", "kitti", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    next_id = 1  # AB3DMOT's one counter from 1, over the classes in cat_list order
    for category in NUSCENES_ORDER:
        ref = _reference(root, entries, "centerpoint", category, next_id)
        for e in entries:
            path = out / category / f"{e.name}.txt"
            ref_path = tmp_path / "ref" / category / f"{e.name}.txt"
            write_tracking(ref_path, ref.tables[e.name])
            assert path.read_bytes() == ref_path.read_bytes()  # the preset of this file's table
            table = read_tracking(path)
            assert len(table) > 0 and set(table.type.tolist()) == {category.capitalize()}
            assert table.track_id.min() >= next_id
        assert ref.ids_used > 0
        assert f"category {category}: {out / category}, ids from {next_id}" \
               f" ({ref.ids_used} created)" in printed
        next_id += ref.ids_used
    assert f"ids: {next_id - 1} created over 7 classes, from 1" in printed
    assert "created); greedy, dist_3d <= 6 m, min_hits 3, max_age 2" in printed  # bicycle
    # the presets matter: the KITTI-car default (Hungarian, -0.2, min_hits 3) writes other files
    default = track_sequences([root / "detection" / "centerpoint_Car_val"], entries,
                              TrackerConfig.preset("ab3dmot"), types=[2])
    assert len(default.tables["scene-0003"]) != len(read_tracking(out / "car" /
                                                                  "scene-0003.txt"))


def test_megvii_and_all_types_in_one_folder(nuscenes_set, tmp_path):
    root, entries = nuscenes_set
    out = tmp_path / "out"
    assert cli.main(["track", "--dataset", "nuscenes", "--detector", "megvii",
                     "--detections", str(root / "detection" / "centerpoint_all_val"),
                     "--seqmap", str(root / "seqmap.txt"), "--category", "pedestrian",
                     "--poses", str(root / "oxts"), "--axes", "kitti", "--out", str(out)]) == 0
    ref = _reference(root, entries, "megvii", "pedestrian", 1,  # dist_3d 2 m, min_hits 1
                     root / "detection" / "centerpoint_all_val")
    for e in entries:  # one class: OUT itself
        write_tracking(tmp_path / "ref" / f"{e.name}.txt", ref.tables[e.name])
        assert (out / f"{e.name}.txt").read_bytes() == \
            (tmp_path / "ref" / f"{e.name}.txt").read_bytes()


def test_type_ids_and_names_follow_the_dataset(nuscenes_set, tmp_path, capsys):
    root, _ = nuscenes_set
    det = root / "detection" / "centerpoint_all_val"
    path = det / "scene-0003.txt"
    assert set(read_detections(path, NUSCENES_TYPES).type.tolist()) == set(range(1, 8))
    with pytest.raises(DataFormatError, match=r":\d+: type id not in the class table \(1 Pedes"
                                              r"trian, 2 Car, 3 Cyclist; .*\(4\)"):
        read_detections(path)  # KITTI's table by default
    argv = ["track", "--detections", str(det), "--seqmap", str(root / "seqmap.txt")]
    assert cli.main([*argv, "--out", str(tmp_path / "kitti")]) == 2
    assert "type id not in the class table" in capsys.readouterr().err
    assert cli.main([*argv, "--dataset", "nuscenes", "--out", str(tmp_path / "nu")]) == 0
    written = set(read_tracking(tmp_path / "nu" / "scene-0003.txt").type.tolist())
    assert written == set(NUSCENES_TYPES.values())  # Bicycle, not Cyclist
    printed = capsys.readouterr().out
    assert f"results: {tmp_path / 'nu'}, ids from 1 (" in printed


@pytest.mark.parametrize("extra, problem", [
    (["--category", "car"], "detector must be one of ('centerpoint', 'megvii')"),
    (["--detector", "megvii"], "--detector selects the per-class settings of --category"),
    (["--category", "cyclist", "--detector", "megvii"], "category must be one of"),
])
def test_nuscenes_options_are_checked(nuscenes_set, tmp_path, capsys, extra, problem):
    root, _ = nuscenes_set
    assert cli.main(["track", "--dataset", "nuscenes", "--detections",
                     str(root / "detection" / "centerpoint_all_val"), "--seqmap",
                     str(root / "seqmap.txt"), "--out", str(tmp_path / "o"), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert problem in err and len(err.splitlines()) == 1


def _kitti_set(tmp_path):
    rows = [[f, kind, 0, 0, 50, 80, 0.9, *SIZES[{1: 1, 2: 2, 3: 3}[kind]],
             6.0 * k + 0.2 * f, 1.6, 15.0 + 0.1 * f, 0.0, 0.0]
            for f in range(8) for k, kind in enumerate((2, 2, 1, 3))]
    v = np.asarray(rows, dtype=np.float64)
    det = tmp_path / "det"
    write_detections(det / "0000.txt", DetectionTable(v[:, 0].astype(np.int64),
                                                      v[:, 1].astype(np.int64), v[:, 2:6],
                                                      v[:, 6], v[:, 7:14], v[:, 14]))
    write_seqmap(det / "seqmap.txt", [SeqMapEntry("0000", 0, 7)])
    return det


def test_config_and_category_one_rule(tmp_path, capsys):
    det = _kitti_set(tmp_path)
    clash = tmp_path / "clash.yaml"
    clash.write_text("preset: ab3dmot\noverrides:\n  threshold: -0.3\n  min_hits: 1\n")
    argv = ["track", "--detections", str(det), "--category", "car"]
    assert cli.main([*argv, "--config", str(clash), "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{clash}: overrides set threshold, min_hits, which --category replaces" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "a").exists()
    # a config that sets none of the per-class fields: its other fields apply
    other = tmp_path / "other.yaml"
    other.write_text("preset: ab3dmot\noverrides:\n  p0_diag: [5, 5, 5, 5, 5, 5, 5, 900, 900,"
                     " 900]\n")
    out = tmp_path / "b"
    assert cli.main([*argv, "--config", str(other), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"category car: {out}, ids from 1" in printed  # what it prints is where it writes
    cfg = TrackerConfig.preset("ab3dmot", p0_diag=(5.0,) * 7 + (900.0,) * 3,
                               **dict(zip(("algorithm", "metric", "threshold", "min_hits",
                                           "max_age"), AB3DMOT_KITTI["car"], strict=True)))
    ref = track_sequences([det], [SeqMapEntry("0000", 0, 7)], cfg, types=[2])
    write_tracking(tmp_path / "ref.txt", ref.tables["0000"])
    assert (out / "0000.txt").read_bytes() == (tmp_path / "ref.txt").read_bytes()


def test_a_bad_pose_matrix_is_one_line_naming_file_and_frame(tmp_path, nuscenes_set, capsys):
    root, entries = nuscenes_set
    oxts = tmp_path / "oxts"
    oxts.mkdir()
    for src in (root / "oxts").iterdir():
        (oxts / src.name).write_bytes(src.read_bytes())
    bad = json.loads((oxts / "scene-0003.json").read_text())
    bad[4][0][1] = 0.3  # not a rotation any more
    (oxts / "scene-0003.json").write_text(json.dumps(bad))
    assert cli.main(["track", "--dataset", "nuscenes", "--detections",
                     str(root / "detection" / "centerpoint_all_val"), "--seqmap",
                     str(root / "seqmap.txt"), "--poses", str(oxts), "--axes", "kitti",
                     "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{oxts / 'scene-0003.json'}: matrix 4 (frame 4): rotation not orthonormal" in err
    assert len(err.splitlines()) == 1
