"""One sweep seed: the learner a config names, its config moved into the seed's folder, the
``test`` sibling of a ``train`` folder."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from learners.sweep_seed import (
    evaluate_on_test,
    infer_learner,
    seed_config,
    sibling_test_folder,
    train_seed,
)
from trackenv import cli

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize("name, learner", [
    ("ppo_synthetic", "ppo"), ("ppo_v2v4real", "ppo"), ("reinforce_synthetic", "reinforce"),
    ("supervised_synthetic", "supervised"), ("supervised_v2v4real", "supervised"),
    ("existence_v2v4real", "existence")])
def test_each_config_names_its_learner(name, learner):
    raw = yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())
    assert infer_learner(raw, name) == learner


def test_a_config_of_no_learner_is_refused():
    raw = yaml.safe_load((CONFIGS / "strict_v2v4real.yaml").read_text())
    with pytest.raises(ValueError, match="strict_v2v4real: names no single learner"):
        infer_learner(raw, "strict_v2v4real")
    with pytest.raises(ValueError, match="algorithm must be ppo or reinforce"):
        infer_learner({"algorithm": "sac"}, "x.yaml")


def test_seed_config_writes_only_into_the_seed_folder(tmp_path):
    learner, config = seed_config(CONFIGS / "ppo_synthetic.yaml",
                                  ["lr=0.01", "data.synth_frames=40", "net.hidden=[8]"], 7,
                                  tmp_path / "seed-7")
    assert learner == "ppo" and config.seed == 7 and config.out_dir == str(tmp_path / "seed-7")
    assert config.checkpoint == "" and config.progress is False
    assert (config.lr, config.data.synth_frames, config.net.hidden) == (0.01, 40, (8,))
    _, existence = seed_config(CONFIGS / "existence_v2v4real.yaml", [], 2, tmp_path / "seed-2")
    assert existence.out == str(tmp_path / "seed-2" / "v2v4real_existence.json")


@pytest.mark.parametrize("item, match", [
    ("out_dir=/elsewhere", "the sweep sets"), ("checkpoint=x.pt", "the sweep sets"),
    ("no_such=1", "no config field 'no_such'"), ("lr", "KEY=VALUE"),
    ("lr.x=1", "'lr' is not a config section"), ("lr=fast", "lr")])
def test_bad_set_is_refused(tmp_path, item, match):
    with pytest.raises(ValueError, match=match):
        seed_config(CONFIGS / "ppo_synthetic.yaml", [item], 0, tmp_path)


def test_the_test_folder_beside_a_train_folder():
    assert sibling_test_folder("d/detections/pp/train/ego") == Path("d/detections/pp/test/ego")
    assert sibling_test_folder("d/labels/train") == Path("d/labels/test")
    with pytest.raises(ValueError, match="no 'train' folder"):
        sibling_test_folder("d/labels/val")


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_supervised_and_existence_seeds_train_and_report_both_protocols(tmp_path):
    supervised = _write(tmp_path / "sup.yaml", """\
data: {source: synthetic, synth_sequences: 1, synth_val_sequences: 1, synth_test_sequences: 1,
       synth_frames: 20}
net: {use_bev: false, hidden: [8], positional: {num_frequencies: 2}}
window: 5
segment_frames: 10
batch_segments: 2
epochs: 1
""")
    assert cli.main(["synth", "--out", str(tmp_path / "d"), "--sequences", "2", "--frames", "20",
                     "--splits", "train,test"]) == 0
    existence = _write(tmp_path / "ex.yaml", f"""\
detections: [{tmp_path}/d/detections/train/ego, {tmp_path}/d/detections/train/1]
labels: {tmp_path}/d/labels/train
hidden: [4]
steps: 20
folds: 1
""")
    for path, learner, chosen in ((supervised, "supervised", {0, 1}), (existence, "existence",
                                                                        {None})):
        kind, config = seed_config(path, [], 1, tmp_path / learner)
        assert kind == learner
        assert train_seed(kind, config, log=lambda *_: None)["chosen"] in chosen
        metrics = evaluate_on_test(kind, config)
        assert set(metrics) == {"reference", "strict"}
        assert all(0 <= m["AMOTA"] <= 1 and 0 < m["Recall"] <= 1 for m in metrics.values())
    assert (tmp_path / "supervised" / "best_policy.pt").is_file()
    # the file name of the config's out (here its default) and the fit's log, in the seed folder
    assert sorted(p.name for p in (tmp_path / "existence").iterdir()) == [
        "log.csv", "log.json", "metrics", "v2v4real_existence.json"]
