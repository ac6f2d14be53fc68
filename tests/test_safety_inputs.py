"""Issue 16, silent wrong results: implausible detections, mixed result columns, unranked track
scores, unbounded config values (``trackenv.data.v2v4real``, ``trackenv eval``,
``EnvConfig``, ``TrackerConfig``)."""

from __future__ import annotations

import json

import pytest
import torch

from trackenv import cli
from trackenv.data.v2v4real import DataFormatError, read_detections, read_tracking
from trackenv.envs import functional as core
from trackenv.tracker import TrackerConfig

GOOD = [0, 2, 0, 0, 0, 0, 0.58, 1.69, 2.03, 4.13, -20.65, -1.19, -0.14, 0.02, 0.0]


def _line(**fields) -> str:
    index = {"type": 1, "score": 6, "h": 7, "l": 9, "x": 10, "y": 11, "z": 12, "ry": 13}
    v = list(GOOD)
    for k, value in fields.items():
        v[index[k]] = value
    return ",".join(str(x) for x in v)


@pytest.mark.parametrize("fields, problem", [
    ({"x": 2e4}, "|x|, |y| or |z|"), ({"y": -1e5}, "|x|, |y| or |z|"),
    ({"z": 1e30}, "|x|, |y| or |z|"), ({"l": 5e3}, "box size"), ({"h": 0.0}, "box size"),
    ({"ry": 1e12}, "|ry|"), ({"score": float("nan")}, "field 7 is not finite ('nan')"),
    ({"score": float("-inf")}, "field 7 is not finite ('-inf')"), ({"type": 9}, "type id"),
])
def test_implausible_detections_are_rejected_at_their_line(tmp_path, fields, problem):
    path = tmp_path / "0000.txt"
    path.write_text(_line() + "\n" + _line(**fields) + "\n")
    with pytest.raises(DataFormatError) as err:
        read_detections(path)
    assert str(err.value).startswith(f"{path}:2: ") and problem in str(err.value)


def test_plausible_edge_values_are_accepted(tmp_path):
    path = tmp_path / "0000.txt"
    path.write_text(_line(score=0.0) + "\n" + _line(score=1.0, x=-9999.0, l=999.0, type=1) + "\n")
    assert len(read_detections(path)) == 2


def test_any_finite_score_is_accepted_as_written(tmp_path):
    # issue 29: detectors write logits (AB3DMOT's KITTI PointRCNN files: -0.85 .. 16.3)
    path = tmp_path / "0000.txt"
    scores = [-0.85, 16.3, 1e30, -0.5]
    path.write_text("".join(_line(score=v) + "\n" for v in scores))
    assert read_detections(path).score.tolist() == scores


LABEL = "{f} {i} Car 0 0 0 0 0 0 0 1.5 2.0 4.0 {x} -0.9 10.0 0.02"


def test_results_mixing_17_and_18_fields_are_rejected(tmp_path):
    path = tmp_path / "0000.txt"
    path.write_text(LABEL.format(f=0, i=1, x=1.0) + " 0.9\n" + LABEL.format(f=1, i=1, x=1.0)
                    + "\n")
    with pytest.raises(DataFormatError, match=rf"^{path}:2: 17 fields, but line 1 has 18"):
        read_tracking(path)


def _eval_folders(tmp_path, scores):
    """Labels of 2 objects over 6 frames and results with the given per-object scores
    (None: no score column)."""
    labels, tracks = tmp_path / "labels", tmp_path / "tracks"
    labels.mkdir()
    tracks.mkdir()
    (labels / "seqmap.txt").write_text("0000 empty 000000 000005\n")
    lab, res = [], []
    for f in range(6):
        for i, x in ((1, 0.0), (2, 20.0)):
            lab.append(LABEL.format(f=f, i=i, x=x))
            line = LABEL.format(f=f, i=i, x=x + 0.1)
            res.append(line if scores is None else f"{line} {scores[i - 1]}")
    (labels / "0000.txt").write_text("\n".join(lab) + "\n")
    (tracks / "0000.txt").write_text("\n".join(res) + "\n")
    return ["eval", "--tracks", str(tracks), "--labels", str(labels)]


@pytest.mark.parametrize("scores, warned", [(None, "no score column"),
                                            ((0.5, 0.5), "every track score is 0.5"),
                                            ((0.9, 0.4), None)])
def test_eval_warns_when_scores_rank_nothing(tmp_path, capsys, scores, warned):
    assert cli.main(_eval_folders(tmp_path, scores)) == 0
    err = capsys.readouterr().err
    if warned is None:
        assert "AMOTA needs a ranking" not in err
    else:
        assert "AMOTA needs a ranking of track scores" in err and warned in err


def _one_box_tracks(folder, scores):
    """Labels of ``len(scores)`` objects, one per frame (each its own track), and results
    matching them with the given track scores."""
    labels, tracks = folder / "labels", folder / "tracks"
    labels.mkdir(parents=True)
    tracks.mkdir()
    (labels / "seqmap.txt").write_text(f"0000 empty 000000 {len(scores) - 1:06d}\n")
    lab = [LABEL.format(f=f, i=f, x=0.0) for f in range(len(scores))]
    res = [f"{LABEL.format(f=f, i=f, x=0.1)} {score}" for f, score in enumerate(scores)]
    (labels / "0000.txt").write_text("\n".join(lab) + "\n")
    (tracks / "0000.txt").write_text("\n".join(res) + "\n")
    return ["eval", "--tracks", str(tracks), "--labels", str(labels)]


def test_eval_warns_when_tied_scores_span_recall_levels(tmp_path, capsys):
    """50 one-box tracks (each 1/50 of the recall, under one 1/40 step): distinct scores give
    one threshold per recall level; 20 of them tied at 0.9 span 16 levels, which share that
    threshold, and the warning says so (the evaluation averages a track's scores, so the ties
    that matter are between tracks)."""
    distinct = [round(0.99 - 0.01 * k, 2) for k in range(50)]
    assert cli.main(_one_box_tracks(tmp_path / "distinct", distinct)) == 0
    assert "share their score threshold" not in capsys.readouterr().err
    tied = [0.9] * 20 + distinct[20:]
    assert cli.main(_one_box_tracks(tmp_path / "tied", tied)) == 0
    err = capsys.readouterr().err
    assert "recall levels share their score threshold" in err and "tied scores, e.g. 0.9" in err


def test_eval_json_dash_writes_stdout(tmp_path, capsys):
    assert cli.main(_eval_folders(tmp_path, (0.9, 0.4)) + ["--json", "-"]) == 0
    out = capsys.readouterr()
    assert 0.0 <= json.loads(out.out)["AMOTA"] <= 1.0 and "AMOTA" in out.err
    assert not (tmp_path / "-").exists()


def test_env_action_scale_is_bounded_and_the_bound_stays_finite():
    with pytest.raises(ValueError, match="action_scale"):
        core.EnvConfig(action_scale=1e19)
    config = core.EnvConfig(action_scale=core.MAX_ACTION_SCALE)
    data = core.default_data(seed=0, split="train")
    episodes = core.sample_episodes(data, 2, window=6,
                                    generator=torch.Generator().manual_seed(0))
    state, obs = core.reset(data, episodes, config=config)
    for _ in range(6):
        action = torch.ones(obs["det_mask"].shape + (core.ACTION_DIM,))
        state, obs, reward, _ = core.step(data, state, action, config=config)
        assert torch.isfinite(reward).all()
        assert torch.isfinite(obs["tracks_box"]).all()


@pytest.mark.parametrize("kwargs, key", [
    ({"first_id": 10**23}, "first_id"), ({"first_id": -5}, "first_id"),
    ({"capacity": 10**11}, "capacity"), ({"r_diag": (1e-300,) * 7}, "r_diag"),
    ({"p0_diag": (1e30,) * 10}, "p0_diag"),
])
def test_tracker_config_refuses_values_past_its_limits(kwargs, key):
    with pytest.raises(ValueError, match=f"TrackerConfig.{key}"):
        TrackerConfig.preset("dmstrack", **kwargs)
