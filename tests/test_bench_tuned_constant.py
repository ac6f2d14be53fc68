"""bench/tuned_constant.py: the tuned constant covariance is chosen on held-out train only, its
``sigma = 1`` is the preset's constant covariance, and ``--no-test`` reads no test data."""

from __future__ import annotations

import dataclasses

import yaml

from bench import tuned_constant
from learners.pg_config import PGConfig
from learners.sets import DataConfig, evaluate_policy, load_eval_sets
from trackenv.envs import functional as core
from trackenv.tracker import TrackerConfig

TINY = DataConfig(source="synthetic", synth_sequences=1, synth_val_sequences=1,
                  synth_test_sequences=1, synth_frames=20)


def _held():
    return load_eval_sets(TINY)[1]


def test_sigma_one_is_the_presets_constant_covariance():
    env = core.EnvConfig(preset="dmstrack")
    assert tuned_constant.constant_config(env, 1.0).tracker_config() == env.tracker_config()
    two = tuned_constant.constant_config(env, 2.0).tracker_config()
    assert two == TrackerConfig.preset("dmstrack", p0_diag=(4.0,) * 3 + (1.0,) * 7,
                                       r_diag=(4.0,) * 3 + (1.0,) * 4)


def test_the_choice_is_the_best_held_out_amota_of_the_grid():
    held = _held()
    config = PGConfig(data=TINY, preset="dmstrack")
    grid = (0.3, 1.0, 2.5)
    chosen = tuned_constant.choose(config, held, grid, log=lambda line: None)
    # the same numbers through the learners' evaluation of a hand-built tracker configuration
    amota = {}
    for sigma in grid:
        p0 = (sigma * sigma,) * 3 + (1.0,) * 7
        r = (sigma * sigma,) * 3 + (1.0,) * 4
        env = dataclasses.replace(config.env_config(), tracker=TrackerConfig.preset(
            "dmstrack", p0_diag=p0, r_diag=r))
        amota[sigma] = evaluate_policy(held, None, config=env)["AMOTA"]
    assert amota[chosen] == max(amota.values())
    assert len(set(amota.values())) > 1  # the grid's settings track differently


def test_no_test_reads_only_the_held_out_part(tmp_path, monkeypatch, capsys):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump({"algorithm": "ppo", "preset": "dmstrack",
                                      "data": dataclasses.asdict(TINY)}))
    monkeypatch.setitem(tuned_constant.TABLES, "synthetic", str(config))
    asked = []
    real = tuned_constant.load_eval_sets

    def recording(data, *, test):
        asked.append(test)
        return real(data, test=test)

    monkeypatch.setattr(tuned_constant, "load_eval_sets", recording)
    assert tuned_constant.main(["--tables", "synthetic", "--no-test", "--grid", "0.5", "1.0"]) == 0
    out = capsys.readouterr().out
    assert asked == [False]
    assert "chosen on held-out train: sigma = " in out and "test read" not in out
    assert [line.split(" | ")[0] for line in out.splitlines() if line.startswith("| 0.5 ")
            or line.startswith("| 1.0 ")] == ["| 0.5", "| 1.0"]
