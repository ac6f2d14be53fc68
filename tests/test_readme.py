"""The README as a newcomer runs it (issue 33): every command of its ``bash`` blocks (and the
inline ``.venv/bin/...`` and ``python -m bench.NAME`` commands) and every ``python`` snippet.

What needs no data runs:
- the ``python`` snippet runs as a script (a fresh interpreter, from the repository root; its
  V2V4Real line only where the files are) and prints what it says;
- the main job (``trackenv track``) runs and writes nothing;
- the learner commands on synthetic data run as written at tiny sizes (``--set``, a temporary
  ``--out-dir``), each writing its log and a policy that loads; ``examples/ppo_torchrl.py
  --iterations 2 --save actor.pt`` and the CLI run of that actor are run at tiny sizes by
  ``tests/test_examples.py``, ``python -m bench.NAME --help`` by ``tests/test_bench.py``;
- every program the README names answers ``--help``.
Every other command (V2V4Real tracking and training, sweeps, KITTI paths that do not ship, bench
scripts) has its arguments checked: the program runs up to its own ``parse_args``, which must
accept them, and the configs and checkpoints it names exist and load (V2V4Real paths exist
where the data is). Listed, not run: the set-up (``pip install``) and the test suite itself
(:data:`LISTED`).
"""
from __future__ import annotations

import argparse
import ast
import json
import os
import re
import runpy
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DATA = REPO.parent / "shared" / "data" / "v2v4real"
PYTHONS = (".venv/bin/python", "python")
TRACKENVS = (".venv/bin/trackenv", "trackenv")
LISTED = ("-m venv", "-m pytest")  # the set-up and the suite: named here, not run
# runpy runs a learner module as __main__ after the package imported it (harmless here)
pytestmark = pytest.mark.filterwarnings("ignore:.*found in sys.modules:RuntimeWarning")


class _ArgsAccepted(BaseException):
    """Raised by the patched ``parse_args`` once a program's parser accepted its arguments."""


def _fenced(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", text, re.S)


def _lines(body: str) -> list[str]:
    """Logical lines of a shell block (``\\`` continuations joined), comments and blanks out."""
    out, pending = [], ""
    for line in body.splitlines():
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line = (pending + line).strip()
        pending = ""
        if line and " ".join(shlex.split(line, comments=True)):
            out.append(line)
    return out


def readme_commands() -> list[str]:
    """Every command line of the README, in order: the ``bash`` blocks, then the inline
    ``.venv/bin/...`` and ``python -m bench.NAME`` commands of the prose."""
    text = README.read_text(encoding="utf-8")
    commands = [line for body in _fenced(text, "bash") for line in _lines(body)]
    prose = re.sub(r"```.*?```", "", text, flags=re.S).replace("\n", " ")
    return commands + [span for span in re.findall(r"`([^`]+)`", prose)
                       if re.match(r"\.venv/bin/|(\w+=\S+ )*python -m bench\.", span)]


def _expand(tokens: list[str], env: dict) -> list[str]:
    return [re.sub(r"\$(\w+)", lambda m: env.get(m.group(1), m.group(0)), t) for t in tokens]


def parse(line: str, env: dict):
    """``(kind, target, argv)``: ``("set", NAME, [VALUE])``, ``("listed", line, [])``,
    ``("module", MODULE, argv)`` or ``("script", PATH, argv)``; ``env`` gets the assignments."""
    if any(mark in line for mark in LISTED):
        return "listed", line, []
    tokens = _expand(shlex.split(line, comments=True), env)
    while tokens and re.fullmatch(r"\w+=\S*", tokens[0]):
        name, _, value = tokens.pop(0).partition("=")
        if not tokens:
            env[name] = value
            return "set", name, [value]
    if tokens[0] in TRACKENVS:
        return "module", "trackenv", tokens[1:]
    if tokens[0] in PYTHONS and tokens[1] == "-m":
        return "module", tokens[2], tokens[3:]
    if tokens[0] in PYTHONS and tokens[1].endswith(".py"):
        return "script", tokens[1], tokens[2:]
    raise AssertionError(f"README command of no known kind: {line}")


def _parsed_commands():
    env = {}
    return [(line, *parse(line, env)) for line in readme_commands()]


def _run_program(kind: str, target: str, argv: list[str], monkeypatch):
    """Run ``target`` as ``python -m`` / a script with ``argv``, in this interpreter."""
    monkeypatch.setattr(sys, "argv", [target] + argv)
    if kind == "module":
        runpy.run_module(target, run_name="__main__", alter_sys=True)
    else:
        runpy.run_path(str(REPO / target), run_name="__main__")


def _accepted(kind, target, argv, monkeypatch) -> argparse.Namespace:
    """The namespace the program's own parser makes of ``argv`` (nothing after it runs)."""
    original = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        raise _ArgsAccepted(original(self, args, namespace))

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    try:
        _run_program(kind, target, argv, monkeypatch)
    except _ArgsAccepted as done:
        return done.args[0]
    except SystemExit as exc:
        raise AssertionError(f"{target} {shlex.join(argv)}: refused its arguments"
                             f" (exit {exc.code})") from None
    raise AssertionError(f"{target} {shlex.join(argv)}: ran without parsing arguments")


def _config_loads(target: str, argv: list[str], path: str) -> None:
    """The ``--config`` file loads as the program reads it."""
    from trackenv.config_io import load_config

    assert (REPO / path).is_file(), path
    if target == "trackenv" and argv[0] == "track":
        from trackenv.commands.track import load_run_config

        load_run_config(REPO / path)
    elif target == "trackenv" and argv[0] == "sweep":
        from learners.sweep_seed import seed_config

        seed_config(REPO / path, [], 0, "unused")
    else:
        import learners.existence
        import learners.pg_config
        import learners.ppo_lifecycle
        import learners.supervised_config

        cls = {"learners.ppo": learners.pg_config.PGConfig,
               "learners.reinforce": learners.pg_config.PGConfig,
               "learners.supervised": learners.supervised_config.SupervisedConfig,
               "learners.existence": learners.existence.ExistenceConfig,
               "learners.ppo_lifecycle": learners.ppo_lifecycle.LifecycleConfig}[target]
        load_config(REPO / path, cls)


def test_every_readme_command_is_of_a_known_kind_and_its_arguments_are_accepted(monkeypatch):
    """Each command's program accepts its arguments, and the repository files it names
    (configs, checkpoints) exist and load; V2V4Real paths exist where the data is."""
    monkeypatch.chdir(REPO)
    checked = 0
    for line, kind, target, argv in _parsed_commands():
        if kind in ("set", "listed"):
            continue
        _accepted(kind, target, argv, monkeypatch)
        checked += 1
        for flag, value in zip(argv, argv[1:], strict=False):
            if flag == "--config":
                _config_loads(target, argv, value)
            if value.startswith("checkpoints/") or value.startswith("configs/"):
                assert (REPO / value).is_file(), f"{line}: {value} does not exist"
            if value.startswith("../shared/data/v2v4real") and DATA.is_dir():
                assert (REPO / value).exists(), f"{line}: {value} does not exist"
    assert checked >= 20  # the README's blocks are all read


def test_the_listed_commands_are_the_set_up_and_the_suite():
    listed = [line for line, kind, *_ in _parsed_commands() if kind == "listed"]
    assert len(listed) == 2 and listed[1] == ".venv/bin/python -m pytest -q"
    setup = shlex.split(listed[0], comments=True)
    assert setup[:3] == ["python3", "-m", "venv"] and "torch==2.13.0" in setup  # the pinned torch
    assert [setup[i + 1] for i, word in enumerate(setup) if word == "&&"] == [
        ".venv/bin/pip"] * (setup.count("&&"))  # the rest: pip installs into the venv


def test_every_program_the_readme_names_answers_help(monkeypatch, capsys):
    programs = {(kind, target, argv[0] if target == "trackenv" else None)
                for _, kind, target, argv in _parsed_commands() if kind in ("module", "script")}
    for kind, target, command in sorted(programs, key=str):
        argv = ([command] if command else []) + ["--help"]
        with pytest.raises(SystemExit) as exc:
            _run_program(kind, target, argv, monkeypatch)
        assert exc.value.code == 0, (target, argv)
        assert "usage:" in capsys.readouterr().out


def test_the_main_job_runs(monkeypatch, tmp_path, capsys):
    from trackenv import cli

    assert ("module", "trackenv", ["track"]) in [tuple(c[1:]) for c in _parsed_commands()]
    monkeypatch.chdir(tmp_path)  # it writes nothing: the run goes to a temporary folder
    assert cli.main(["track"]) == 0
    out = capsys.readouterr().out
    assert "AMOTA" in out and "frames/s" in out
    assert list(tmp_path.iterdir()) == []


# the README's learner commands on data that needs no files, run at tiny sizes (same config)
TINY = ["iterations=1", "num_envs=2", "frames_per_env=4", "window=4", "epochs=1",
        "minibatch=8", "eval_every=1", "net.hidden=[8]", "value_hidden=[8]",
        "data.synth_sequences=1", "data.synth_val_sequences=1", "data.synth_test_sequences=1",
        "data.synth_frames=12"]
TINY_EXTRA = {"learners.ppo_lifecycle": ["burn_in=1"]}  # burn-in frames within the window


def _synthetic_learner_commands():
    import yaml

    found = []
    for _, kind, target, argv in _parsed_commands():
        if kind == "module" and target.startswith("learners.") and "--config" in argv:
            config = yaml.safe_load((REPO / argv[argv.index("--config") + 1]).read_text())
            if config.get("data", {}).get("source") == "synthetic":
                found.append((target, argv))
    return found


def test_the_synthetic_learner_commands_train_at_tiny_sizes(monkeypatch, tmp_path):
    """Each README learner command on synthetic data, as written plus tiny sizes and a
    temporary ``--out-dir``, trains its iterations, writes its log and a policy that loads,
    and leaves the shipped checkpoints as they are."""
    from learners.ppo_lifecycle import load_lifecycle_policy
    from trackenv.policy.covariance_network import load_policy

    commands = _synthetic_learner_commands()
    assert [t for t, _ in commands] == ["learners.ppo", "learners.reinforce",
                                        "learners.ppo_lifecycle"]
    shipped = {p: p.read_bytes() for p in (REPO / "checkpoints").iterdir()}
    monkeypatch.chdir(REPO)
    for target, argv in commands:
        out = tmp_path / target
        with pytest.raises(SystemExit) as exc:
            _run_program("module", target, argv + ["--no-progress", "--out-dir", str(out),
                                                   "--set", *TINY, *TINY_EXTRA.get(target, [])],
                         monkeypatch)
        assert exc.value.code in (0, None), target
        log = json.loads((out / "log.json").read_text())
        history = log["history"] if isinstance(log, dict) else log
        assert [r["iteration"] for r in history] == [0, 1], target
        load = load_lifecycle_policy if target == "learners.ppo_lifecycle" else load_policy
        load(out / "best_policy.pt")
    assert {p: p.read_bytes() for p in (REPO / "checkpoints").iterdir()} == shipped


def test_the_python_snippets_run_as_scripts(tmp_path):
    """The environments snippet runs as a script (no data needed; the V2V4Real env where the
    files are) and prints what the README says it prints."""
    (snippet,) = _fenced(README.read_text(encoding="utf-8"), "python")
    script = tmp_path / "envs_demo.py"
    script.write_text(snippet, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, str(script)], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.splitlines()
    assert "'boxes'" in lines[0] and "tracks_box" not in lines[0]  # the detections
    assert "'tracks_box'" in lines[1] and "'frame'" in lines[1]  # the tracks are in info
    height, width, channels = ast.literal_eval(lines[2].split(")")[0] + ")")
    assert height > 0 and width > 0 and channels == 3 and lines[2].endswith("uint8")
    assert lines[3] == "torch.Size([16, 3])"
    amota = float(re.fullmatch(r"AMOTA (\S+) %", lines[-1]).group(1))
    assert 0 < amota < 100
