"""``trackenv synth`` and ``trackenv plot`` through the command-line entry point."""

from __future__ import annotations

import numpy as np
import pytest

from trackenv.cli import main
from trackenv.data.synthetic import load_scenario
from trackenv.data.v2v4real import load_detection_folders, load_label_folder, read_seqmap

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    assert main(["synth", "--out", str(out), "--seed", "3", "--sequences", "2", "--frames",
                 "30", "--cavs", "2"]) == 0
    return out


def test_synth_writes_both_splits_in_the_v2v4real_layout(data_dir, capsys):
    for split in ("train", "test"):
        seqmap = read_seqmap(data_dir / "labels" / split / "seqmap.txt")
        assert [(e.name, e.num_frames) for e in seqmap] == [("0000", 30), ("0001", 30)]
        labels = load_label_folder(data_dir / "labels" / split, seqmap)
        dets = load_detection_folders(
            [data_dir / "detections" / split / c for c in ("ego", "1")], seqmap)
        assert all(len(labels[e.name]) > 0 and len(dets[e.name][1]) > 0 for e in seqmap)
        assert (data_dir / "detections" / split / "0001.npz").is_file()
    scenario = load_scenario(data_dir, split="train")
    assert scenario.seed == 3 and scenario.config.scene.frames == 30


def test_synth_is_deterministic_and_prints_a_summary(data_dir, tmp_path, capsys):
    assert main(["synth", "--out", str(tmp_path), "--seed", "3", "--sequences", "2",
                 "--frames", "30", "--splits", "test"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("test: 2 sequences, 60 frames")
    for rel in ("labels/test/0000.txt", "detections/test/1/0001.txt", "detections/test/0000.npz"):
        assert (tmp_path / rel).read_bytes() == (data_dir / rel).read_bytes()
    assert not (tmp_path / "labels" / "train").exists()


@pytest.mark.parametrize("argv", [
    ["--frames", "0"],
    ["--cavs", "0"],
    ["--splits", ","],
])
def test_synth_bad_arguments_are_one_line_errors(tmp_path, capsys, argv):
    assert main(["synth", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("trackenv synth: error:") and "\n" not in err


def test_plot_writes_a_png_with_detections_and_tracks(data_dir, tmp_path):
    png = tmp_path / "frame.png"
    tracks = data_dir / "labels" / "test"  # the ground truth as a (perfect) tracking result
    assert main(["plot", "--data", str(data_dir), "--sequence", "0001", "--frame", "12",
                 "--tracks", str(tracks), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    assert png.stat().st_size > 10_000


def test_plot_video_writes_a_gif_of_every_frame(data_dir, tmp_path):
    from PIL import Image

    gif = tmp_path / "seq.gif"
    assert main(["plot", "--data", str(data_dir), "--sequence", "0001", "--video",
                 "--tracks", str(data_dir / "labels" / "test"), "--out", str(gif)]) == 0
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames == 30  # frames 0..29


def test_plot_rejects_a_frame_outside_the_sequence(data_dir, tmp_path, capsys):
    assert main(["plot", "--data", str(data_dir), "--frame", "30",
                 "--out", str(tmp_path / "x.png")]) == 2
    assert "outside 0..29" in capsys.readouterr().err


def test_track_oracle_covariance_on_synthetic_data(data_dir, tmp_path, capsys):
    out = {}
    for covariance in ("constant", "oracle"):
        folder = tmp_path / covariance
        assert main(["track", "--data", str(data_dir), "--covariance", covariance,
                     "--out", str(folder)]) == 0
        lines = capsys.readouterr().out.splitlines()
        out[covariance] = next(line for line in lines if line.startswith("reference"))
        assert (folder / "0001.txt").is_file()
    assert (tmp_path / "constant" / "0000.txt").read_bytes() != \
        (tmp_path / "oracle" / "0000.txt").read_bytes()


def test_track_oracle_covariance_needs_synthetic_data(data_dir, tmp_path, capsys):
    folders = [str(data_dir / "detections" / "test" / c) for c in ("ego", "1")]
    assert main(["track", "--detections", *folders, "--covariance", "oracle",
                 "--out", str(tmp_path)]) == 2
    assert "needs synthetic data" in capsys.readouterr().err


def test_plot_labels_track_ids_above_their_boxes():
    from trackenv.commands.plot import box_corners, label_anchors

    boxes = [[1.5, 2.0, 4.0, 10.0, 0.0, -3.0, 0.3], [1.5, 2.0, 4.0, -20.0, 0.0, 5.0, -1.2]]
    corners = box_corners(np.array(boxes))
    anchors = label_anchors(corners)
    assert np.allclose(anchors[:, 1], corners[:, :, 1].max(axis=1))  # the top-most corner
    assert all(any(np.allclose(a, c) for c in cs) for a, cs in zip(anchors, corners, strict=True))


def test_plot_one_detector_folder(v2v4real, tmp_path, capsys):
    # CoBEVT's detections are one folder (no ego/1 sub-folders)
    png = tmp_path / "cobevt.png"
    tracks = v2v4real / "reference" / "tracks" / "cobevt_ab3dmot"
    assert main(["plot", "--data", str(v2v4real), "--detector", "cobevt", "--sequence", "0001",
                 "--frame", "40", "--tracks", str(tracks), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == PNG_SIGNATURE


def test_plot_without_detections_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "labels" / "test").mkdir(parents=True)
    (tmp_path / "labels" / "test" / "seqmap.txt").write_text("0000 empty 000000 000003\n")
    assert main(["plot", "--data", str(tmp_path), "--detector", "none",
                 "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no NNNN.txt files" in err


def test_plot_draws_the_saved_covariances(data_dir, tmp_path):
    from trackenv.commands.plot import _track_covariances

    tracks = tmp_path / "tracks"
    assert main(["track", "--data", str(data_dir), "--out", str(tracks),
                 "--save-covariance"]) == 0
    ids, cov = _track_covariances(tracks, "0001", 12)
    assert len(ids) > 0 and cov.shape == (len(ids), 2, 2)
    png = tmp_path / "cov.png"
    assert main(["plot", "--data", str(data_dir), "--sequence", "0001", "--frame", "12",
                 "--tracks", str(tracks), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == PNG_SIGNATURE


def test_plot_video_writes_an_mp4_of_every_frame(data_dir, tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    mp4 = tmp_path / "seq.mp4"
    assert main(["plot", "--data", str(data_dir), "--sequence", "0001", "--video", "--fps", "5",
                 "--tracks", str(data_dir / "labels" / "test"), "--out", str(mp4)]) == 0
    assert mp4.read_bytes()[4:8] == b"ftyp"  # an ISO media (MP4) file
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(mp4))
    assert frames == 30 and seconds == pytest.approx(30 / 5)  # frames 0..29 at 5 fps
    meta = next(imageio_ffmpeg.read_frames(str(mp4)))
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq.mp4"]  # no partial file left


def test_plot_video_names_a_missing_writer_and_a_bad_suffix(data_dir, tmp_path, capsys,
                                                            monkeypatch):
    import builtins
    import shutil

    real_import = builtins.__import__

    def no_imageio_ffmpeg(name, *args, **kwargs):
        if name == "imageio_ffmpeg":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_imageio_ffmpeg)
    monkeypatch.setattr(shutil, "which", lambda _: None)
    argv = ["plot", "--data", str(data_dir), "--video", "--out"]
    assert main([*argv, str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pip install imageio-ffmpeg" in err, err
    assert main([*argv, str(tmp_path / "a.avi")]) == 2
    assert "'.avi'" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
