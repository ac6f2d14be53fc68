"""Learner utilities: atomic writes, checkpoint round trip, run logs, learning curves."""

from __future__ import annotations

import csv
import json

import pytest
import torch

from learners.common import (
    LOGGER_DIR,
    RunLog,
    atomic_torch_save,
    atomic_write_text,
    load_checkpoint,
    make_logger,
    plot_learning_curve,
    progress,
    save_checkpoint,
    seed_everything,
)


def test_atomic_write_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "a.txt"
    atomic_write_text(path, "one")
    atomic_write_text(path, "two")
    assert path.read_text() == "two"
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.txt"]
    atomic_torch_save({"x": torch.arange(3)}, tmp_path / "t.pt")
    assert torch.equal(torch.load(tmp_path / "t.pt")["x"], torch.arange(3))


def _model_and_optimizer(seed):
    torch.manual_seed(seed)
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=0.1)
    net(torch.ones(1, 3)).sum().backward()
    opt.step()
    return net, opt


def test_checkpoint_round_trip_restores_modules_optimizers_and_rng(tmp_path):
    net, opt = _model_and_optimizer(0)
    seed_everything(5)
    save_checkpoint(tmp_path / "c.pt", epoch=3, modules={"net": net}, optimizers={"adam": opt},
                    history=[{"epoch": 1, "loss": 0.5}], extra={"best": 0.7})
    expected_draw = torch.rand(4)
    other, other_opt = _model_and_optimizer(1)
    payload = load_checkpoint(tmp_path / "c.pt", modules={"net": other},
                              optimizers={"adam": other_opt})
    assert payload["epoch"] == 3 and payload["extra"]["best"] == 0.7
    assert payload["history"] == [{"epoch": 1, "loss": 0.5}]
    for a, b in zip(net.state_dict().values(), other.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    state_a, state_b = opt.state_dict()["state"], other_opt.state_dict()["state"]
    assert torch.equal(state_a[0]["exp_avg"], state_b[0]["exp_avg"])
    assert torch.equal(torch.rand(4), expected_draw)


def test_checkpoint_rejects_other_files_and_missing_names(tmp_path):
    torch.save({"format": "something else"}, tmp_path / "x.pt")
    net, _ = _model_and_optimizer(0)
    with pytest.raises(ValueError, match="not a trackenv checkpoint"):
        load_checkpoint(tmp_path / "x.pt", modules={"net": net})
    save_checkpoint(tmp_path / "c.pt", epoch=0, modules={"net": net})
    with pytest.raises(ValueError, match="no module named 'critic'"):
        load_checkpoint(tmp_path / "c.pt", modules={"critic": net})
    with pytest.raises(ValueError, match="epoch"):
        save_checkpoint(tmp_path / "c.pt", epoch=-1, modules={"net": net})


def test_run_log_writes_json_and_csv_and_the_curve(tmp_path):
    log = RunLog(tmp_path / "log")
    log.append({"epoch": 0, "val_amota": 0.3, "per_threshold": [1, 2]})
    log.append({"epoch": 1, "train_loss": 0.9, "val_amota": 0.35})
    records = json.loads((tmp_path / "log.json").read_text())
    assert [r["epoch"] for r in records] == [0, 1] and records[0]["per_threshold"] == [1, 2]
    rows = list(csv.DictReader(open(tmp_path / "log.csv")))
    assert rows[1]["train_loss"] == "0.9" and rows[0]["train_loss"] == ""
    assert "per_threshold" not in rows[0]
    plot_learning_curve(records, tmp_path / "curve.png")
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _scalars(folder) -> dict[str, list[tuple[int, float]]]:
    """``{name: [(step, value), ...]}`` of a CSV logger's ``scalars/`` folder."""
    root = folder / LOGGER_DIR / "scalars"
    return {str(p.relative_to(root).with_suffix("")): [
        (int(a), float(b)) for a, b in (line.split(",") for line in p.read_text().splitlines())]
        for p in root.rglob("*.csv")}


RECORDS = [{"epoch": 0, "val_amota": 0.3, "tag": "x", "ok": True, "bad": float("nan")},
           {"epoch": 1, "train_loss": 0.9, "val_amota": 0.35, "per_threshold": [1, 2]}]


def test_run_log_logs_finite_numbers_through_the_torchrl_csv_logger(tmp_path):
    log = RunLog(tmp_path / "log", logger=make_logger("csv", tmp_path))
    for r in RECORDS:
        log.append(r)
    log.close()
    # one file per number, (epoch, value); strings, booleans, NaN and lists are not scalars
    assert _scalars(tmp_path) == {"val_amota": [(0, 0.3), (1, 0.35)], "train_loss": [(1, 0.9)]}
    assert not list(tmp_path.rglob("*.tmp"))  # written atomically
    # a resumed run logs the checkpoint's history again: the files hold exactly it
    (tmp_path / LOGGER_DIR / "scalars" / "val_amota.csv").write_text("0,0.3\n1,0.35\n2,0.4\n")
    resumed = RunLog(tmp_path / "log", RECORDS[:1], logger=make_logger("csv", tmp_path))
    assert _scalars(tmp_path)["val_amota"] == [(0, 0.3)]
    resumed.append({"epoch": 1, "val_amota": 0.5})
    assert _scalars(tmp_path)["val_amota"] == [(0, 0.3), (1, 0.5)]


def test_run_log_groups_name_the_scalars(tmp_path):
    log = RunLog(tmp_path / "log", logger=make_logger("csv", tmp_path), step="step", group="fit")
    log.append({"fit": "fold0", "step": 10, "loss": 0.7})
    log.append({"fit": "all", "step": 10, "loss": 0.6})
    assert _scalars(tmp_path) == {"fold0/loss": [(10, 0.7)], "all/loss": [(10, 0.6)]}


def test_tensorboard_logger_writes_an_event_file(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    log = RunLog(tmp_path / "log", logger=make_logger("tensorboard", tmp_path))
    for r in RECORDS:
        log.append(r)
    log.close()
    events = EventAccumulator(str(tmp_path / LOGGER_DIR))
    events.Reload()
    got = [(e.step, round(e.value, 6)) for e in events.Scalars("val_amota")]
    assert got == [(0, 0.3), (1, 0.35)]


def test_unknown_or_missing_logger_is_refused(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="'wandb'"):
        make_logger("wandb", tmp_path)
    from torchrl.record.loggers import tensorboard

    monkeypatch.setattr(tensorboard, "_has_tb", False)  # as without the tensorboard package
    with pytest.raises(ValueError, match="pip install tensorboard"):
        make_logger("tensorboard", tmp_path)
    assert not (tmp_path / LOGGER_DIR).exists()


def test_progress_can_be_disabled():
    items = [1, 2, 3]
    assert progress(items, enabled=False) is items
    assert list(progress(items, desc="x")) == items


def test_set_reaches_nested_fields_and_keeps_the_rest_of_a_section():
    from learners.common import set_fields
    from learners.pg_common import PGConfig

    base = PGConfig()
    changed = set_fields(base, ["net.hidden=[32]", "lr=0.001", "data.synth_frames=40"])
    assert changed.net.hidden == (32,) and changed.lr == 0.001
    assert changed.data.synth_frames == 40
    assert changed.net.use_bev == base.net.use_bev and changed.net.num_cavs == base.net.num_cavs
    for bad, match in (("net.nope=1", "no config field"), ("lr.x=1", "not a config section"),
                       ("lr", "KEY=VALUE")):
        with pytest.raises(ValueError, match=match):
            set_fields(base, [bad])
