"""Issue 28, one line instead of a traceback and a bound instead of a blow-up: bad run configs,
``--set`` values, checkpoints and existence files, misbehaving outside policies, Ctrl-C, huge
declared networks and data sets, an unreachable Ray address, late validation of the learners'
numbers. Each test is the probe: the command as a user runs it, its exit status, exactly one
line on stderr, and the user's files (md5) as they were."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from probes import md5_tree, one_line_error, run_cli
from scenes import two_cav_folders

from trackenv.config_io import to_dict
from trackenv.envs.features import PositionalConfig
from trackenv.policy.covariance_network import CovarianceNet, CovarianceNetConfig, save_policy
from trackenv.policy.lifecycle_network import LifecycleNet, save_lifecycle_policy

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
SMALL_NET = CovarianceNetConfig(hidden=(8,), positional=PositionalConfig(num_frequencies=2))


@pytest.fixture()
def two_cavs(tmp_path):
    """Detection folders of a receiver and one CAV (two sequences of 12 and 8 frames)."""
    return two_cav_folders(tmp_path / "det", (12, 8))


def _track_refused(capsys, tmp_path, folders, *args, needles=()) -> str:
    """``trackenv track`` of ``folders`` with ``args``: one line holding ``needles``, exit 2,
    no ``--out`` made and the inputs unchanged."""
    before = md5_tree(tmp_path)
    out = tmp_path / "out"
    line = one_line_error(capsys, ["track", "--detections", *folders, "--out", out, *args],
                          *needles)
    assert not out.exists() and md5_tree(tmp_path) == before
    return line


# ------------------------------------------------------------------- run configs, --set


@pytest.mark.parametrize("link, needles", [
    ("5", ("link must be a mapping", "(5)")),
    ("[5]", ("link[0] must be a mapping", "(5)")),
    ('{burst_length: "3"}', ("link: LinkConfig.burst_length must be a number", "'3'")),
    ("{frame_rate_hz: 1.0e+300, latency_ms: 100}",
     ("link: LinkConfig.frame_rate_hz must lie in (0, 1000]", "1e+300")),
    ("{packet_loss: 0.9, loss_model: gilbert_elliott}", ("link: LinkConfig.packet_loss 0.9",)),
])
def test_bad_link_entries_of_a_run_config_are_one_line(two_cavs, tmp_path, capsys, link,
                                                       needles):
    config = tmp_path / "run.yaml"
    config.write_text(f"preset: dmstrack\nlink: {link}\n")
    _track_refused(capsys, tmp_path, two_cavs, "--config", config,
                   needles=(f"{config}:", *needles))


def test_set_with_invalid_yaml_is_one_line_before_anything_is_written(tmp_path, capsys):
    from learners import pg_common, ppo

    out = tmp_path / "run"
    assert pg_common.main(["--config", str(CONFIGS / "ppo_synthetic.yaml"), "--set", "lr=[1",
                           "--out-dir", str(out)], ppo.PPOUpdate(), "ppo") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and not out.exists()
    assert "--set lr=[1: the value '[1' is not valid YAML" in err
    one_line_error(capsys, ["sweep", "--config", CONFIGS / "ppo_synthetic.yaml", "--seeds", "1",
                            "--set", "lr=[1", "--out", tmp_path / "sweep"], "not valid YAML")
    assert not (tmp_path / "sweep").exists()


# ------------------------------------------------------------------- checkpoints, existence


def _covariance_payload() -> dict:
    """What :func:`save_policy` writes for a small network, with an ``action_scale``."""
    return {"format": "trackenv.covariance_net/1", "config": to_dict(SMALL_NET),
            "state_dict": CovarianceNet(SMALL_NET).state_dict(), "action_scale": 1.0}


@pytest.mark.parametrize("change, needles", [
    (lambda p: p.pop("config"), ("config: expected a mapping", "got missing")),
    (lambda p: p.update(config=[1, 2]), ("config: expected a mapping", "[1, 2]")),
    (lambda p: p["config"].update(num_cavs=[2]), ("config.num_cavs: expected an integer",)),
    (lambda p: p["config"].update(init_std=[0.3]), ("config.init_std: expected a number",)),
    (lambda p: p.pop("state_dict"), ("state_dict: expected a mapping of tensors",)),
    (lambda p: p.update(state_dict=[1]), ("state_dict: expected a mapping of tensors",)),
    (lambda p: p.update(action_scale=[2.0]), ("action_scale must be a number", "[2.0]")),
    (lambda p: p.update(action_scale="2"), ("action_scale must be a number", "'2'")),
    (lambda p: p.update(action_scale=1e30), ("action_scale must be a number", "1e+30")),
])
def test_broken_covariance_checkpoints_are_one_line(two_cavs, tmp_path, capsys, change,
                                                    needles):
    payload = _covariance_payload()
    change(payload)
    path = tmp_path / "policy.pt"
    torch.save(payload, path)
    _track_refused(capsys, tmp_path, two_cavs, "--policy", path, needles=(path, *needles))


@pytest.mark.parametrize("change, needles", [
    (lambda p: p.pop("config"), ("config: expected a mapping",)),
    (lambda p: p["config"].update(hidden="64"), ("config.hidden: expected a list", "'64'")),
    (lambda p: p.update(track_score_scale=[4.0]), ("track_score_scale must be a number",)),
    (lambda p: p.update(track_score_scale="4"), ("track_score_scale must be a number", "'4'")),
])
def test_broken_lifecycle_checkpoints_are_one_line(two_cavs, tmp_path, capsys, change, needles):
    payload = save_lifecycle_policy(None, LifecycleNet(), extra={"track_score_scale": 4.0})
    change(payload)
    path = tmp_path / "lifecycle.pt"
    torch.save(payload, path)
    _track_refused(capsys, tmp_path, two_cavs, "--policy", path, needles=(path, *needles))


@pytest.mark.parametrize("change, needles", [
    ({"hidden": "32"}, ("hidden must be a list of widths", "'32'")),
    ({"hidden": [32.5]}, ("hidden must be a list of widths", "[32.5]")),
    ({"hidden": [100000, 100000]}, ("hidden must be a list of widths", "[1, 4096]")),
    ({"params": 5}, ("params must be a list of numbers", "(5)")),
    ({"params": ["a"]}, ("params[0] must be a number", "'a'")),
    ({"features": "confidence"}, ("features 'confidence' differ",)),
])
def test_broken_existence_files_are_one_line(two_cavs, tmp_path, capsys, change, needles):
    payload = json.loads((REPO / "checkpoints" / "synthetic_existence.json").read_text())
    payload.update(change)
    path = tmp_path / "existence.json"
    path.write_text(json.dumps(payload))
    config = tmp_path / "run.yaml"
    config.write_text(f"preset: dmstrack\nexistence: {path}\n")
    _track_refused(capsys, tmp_path, two_cavs, "--config", config, needles=(path, *needles))


def test_a_huge_declared_network_is_refused_before_it_is_built(two_cavs, tmp_path, capsys,
                                                               monkeypatch):
    """A checkpoint declaring ``hidden: [50000, 50000]`` beside small weights allocated 10 GB
    before any weight was checked; now the declared shapes are compared on the ``meta`` device
    (no memory) and no network is built on a real device."""
    from trackenv.policy import covariance_network

    payload = _covariance_payload()
    payload["config"]["hidden"] = [50000, 50000]
    path = tmp_path / "huge.pt"
    torch.save(payload, path)
    built = []

    class Recording(CovarianceNet):
        def __init__(self, config):
            super().__init__(config)
            built.append((config.hidden, self.log_std.device.type))

    monkeypatch.setattr(covariance_network, "CovarianceNet", Recording)
    _track_refused(capsys, tmp_path, two_cavs, "--policy", path,
                   needles=(path, "parameters, above the bound"))
    assert built and all(device == "meta" for _, device in built)
    payload["config"]["hidden"] = [16]  # shapes that do not fit the weights: named
    torch.save(payload, path)
    _track_refused(capsys, tmp_path, two_cavs, "--policy", path,
                   needles=("of this architecture", "the config declares [16,"))


# ------------------------------------------------------------------- outside policies


@pytest.mark.parametrize("factory, needles", [
    ("raising_actor", ("the actor raised RuntimeError: the policy's own bug",)),
    ("out_of_memory_actor", ("the actor raised RuntimeError", "can't allocate memory")),
    ("wrong_shape_actor", ("action of shape", "expected (B, C, D, 10)")),
    ("overwriting_actor", ("changed the observation's 'det_mask'",)),
    ("in_place_actor", ("changed the observation's 'score'",)),
    ("nan_actor", ("action is not finite (nan)",)),
])
def test_misbehaving_outside_policies_are_one_line_naming_them(two_cavs, tmp_path, capsys,
                                                               factory, needles):
    spec = f"safety_actors:{factory}"
    line = _track_refused(capsys, tmp_path, two_cavs, "--preset", "dmstrack",
                          "--policy-module", spec, needles=(spec, *needles))
    assert "second line" not in line


def _interrupted_subprocess(code: str, marker: str, env=None) -> subprocess.CompletedProcess:
    """Run ``python -c code``, wait for ``marker`` on its stdout, send SIGINT, collect it.
    The child starts with SIGINT's default action (a shell's background job inherits it
    ignored, and Python then installs no Ctrl-C handler); one that outlives the wait is
    killed."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")]),
           **(env or {})}
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        for line in proc.stdout:
            if line.startswith(marker):
                break
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_a_looping_torchscript_policy_does_not_ignore_ctrl_c(tmp_path):
    """A scripted ``forward`` runs in torch's C++ interpreter and never returns to Python, whose
    Ctrl-C handler runs only between bytecodes: called directly, a looping policy ignored SIGINT.
    Called through :func:`trackenv.policy.actors.interruptible` (what ``_ScriptActor`` does) the
    wait is interrupted, ``KeyboardInterrupt`` reaches the caller (who cleans up) and the
    process ends with status 130 while the policy thread still loops."""
    code = f"""
import warnings, torch
from safety_actors import Loop
from trackenv.policy.actors import interruptible

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    module = torch.jit.script(Loop())

def announced(x):  # in the policy thread, just before the scripted loop
    print("calling", flush=True)
    return module(x)

try:
    interruptible(announced, torch.zeros(3))
except KeyboardInterrupt:
    open({str(tmp_path / "cleaned")!r}, "w").close()
    raise
"""
    done = _interrupted_subprocess(code, "calling")
    assert done.returncode == 130, done.stderr[-2000:]
    assert (tmp_path / "cleaned").exists() and "KeyboardInterrupt" in done.stderr


def test_a_stuck_python_policy_does_not_ignore_ctrl_c(two_cavs, tmp_path):
    """``trackenv track --policy-module`` with a policy stuck in Python: Ctrl-C ends the run
    (``KeyboardInterrupt``, which ``track`` lets through), and the interrupted run leaves no
    ``--out`` and no temporary folder beside it."""
    marker = tmp_path / "called"
    out = tmp_path / "runs" / "out"
    out.parent.mkdir()
    argv = ["track", "--preset", "dmstrack", "--detections", *map(str, two_cavs), "--out",
            str(out), "--policy-module", "safety_actors:sleeping_actor"]
    full = f"""
import os, sys, threading, time
def announce():  # the policy has been called: it wrote the marker
    while not os.path.exists({str(marker)!r}):
        time.sleep(0.05)
    print("calling", flush=True)
threading.Thread(target=announce, daemon=True).start()
from trackenv import cli
sys.exit(cli.main({argv!r}))
"""
    done = _interrupted_subprocess(full, "calling", env={"TRACKENV_TEST_MARKER": str(marker)})
    assert done.returncode != 0 and done.stderr.rstrip().endswith("KeyboardInterrupt"), \
        done.stderr[-2000:]
    assert list(out.parent.iterdir()) == []


# ------------------------------------------------------------------- Ctrl-C on sweep / plot


def test_ctrl_c_on_sweep_is_one_line_and_130(tmp_path, capsys, monkeypatch):
    import learners.sweep_seed

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(learners.sweep_seed, "seed_config", interrupted)
    code, _, err = run_cli(capsys, ["sweep", "--config", CONFIGS / "ppo_synthetic.yaml",
                                    "--seeds", "1", "--out", tmp_path / "sweep"])
    assert code == 130 and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("trackenv sweep: interrupted (Ctrl-C); no summary.json written")


def test_ctrl_c_on_plot_is_one_line_and_130_and_leaves_no_partial_video(tmp_path, capsys,
                                                                        monkeypatch):
    from trackenv.commands import plot

    data = tmp_path / "data"
    assert run_cli(capsys, ["synth", "--out", data, "--sequences", "1", "--frames", "6",
                            "--splits", "test"])[0] == 0
    before = md5_tree(data)
    calls = []

    def interrupted_at_the_third_frame(*args):
        calls.append(args)
        if len(calls) == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(plot, "_draw_frame", interrupted_at_the_third_frame)
    out = tmp_path / "v" / "seq.gif"
    code, _, err = run_cli(capsys, ["plot", "--data", data, "--video", "--out", out])
    assert code == 130 and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("trackenv plot: interrupted (Ctrl-C); nothing written")
    assert list(out.parent.iterdir()) == [] and md5_tree(data) == before


# ------------------------------------------------------------------- bounds up front


@pytest.mark.parametrize("args, needles", [
    (["--frames", "1000000"], ("an estimated 1341.3 GiB per split", "at most --frames")),
    (["--cavs", "1000"], ("--cavs 1000: at most 64",)),
    (["--sequences", "100000", "--frames", "10"], ("at most --sequences",)),
])
def test_synth_refuses_a_job_beyond_its_memory_bound_up_front(tmp_path, capsys, args, needles):
    one_line_error(capsys, ["synth", "--out", tmp_path / "data", *args], *needles)
    assert list(tmp_path.iterdir()) == []


def _refusing_port() -> int:
    """A local TCP port that refuses connections (bound, then closed)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_ray_address_is_one_line_at_once(two_cavs, tmp_path, capsys):
    """``--ray-address 127.0.0.1:9`` hung past 400 s in Ray's retries; an address that takes no
    TCP connection is now refused before Ray is asked (a refusing port: no timing involved; the
    timeout, a parameter, bounds an address that does not answer)."""
    from trackenv.commands.ray_runs import check_ray_address

    address = f"127.0.0.1:{_refusing_port()}"
    _track_refused(capsys, tmp_path, two_cavs, "--ray-workers", "1", "--ray-address", address,
                   needles=(f"Ray address {address}: no connection", "ray start --head"))
    one_line_error(capsys, ["sweep", "--config", CONFIGS / "ppo_synthetic.yaml", "--seeds", "1",
                            "--address", f"ray://{address}", "--out", tmp_path / "sweep"],
                   "no connection")
    assert not (tmp_path / "sweep").exists()
    with pytest.raises(ValueError, match="within 0.5 s"):
        check_ray_address(address, timeout_s=0.5)
    with pytest.raises(ValueError, match="expected auto, HOST:PORT"):
        check_ray_address("no-port")


# ------------------------------------------------------------------- late validation


def test_learner_overrides_are_checked_before_the_run_folder_is_touched(tmp_path, capsys):
    """``learners.ppo --iterations -5`` was accepted and overwrote its run folder; every
    learner's count override is now refused first, the folder left as it was."""
    from learners import pg_common, ppo, ppo_lifecycle, supervised

    out = tmp_path / "run"
    out.mkdir()
    (out / "best_policy.pt").write_bytes(b"the user's previous run")
    before = md5_tree(out)
    runs = [
        lambda: pg_common.main(["--config", str(CONFIGS / "ppo_synthetic.yaml"), "--iterations",
                                "-5", "--out-dir", str(out)], ppo.PPOUpdate(), "ppo"),
        lambda: ppo_lifecycle.main(["--config", str(CONFIGS / "ppo_lifecycle_synthetic.yaml"),
                                    "--iterations", "-5", "--out-dir", str(out)]),
        lambda: supervised.main(["--config", str(CONFIGS / "supervised_synthetic.yaml"),
                                 "--epochs", "-5", "--out-dir", str(out)]),
    ]
    for run in runs:
        assert run() == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err and "(-5)" in err, err
        assert md5_tree(out) == before


@pytest.mark.parametrize("item, needles", [
    ("seed=100000000000000000000000", ("PGConfig.seed must lie in [0, 4294967295]",)),
    ("threads=0", ("PGConfig.threads must lie in [1, 1024] (0)",)),
    ("lr=.nan", ("PGConfig.lr must be a finite number (nan)",)),
    ("num_envs=true", ("num_envs: expected an integer, got True",)),
    ("data.synth_seed=-1", ("DataConfig.synth_seed must lie in [0, 4294967295] (-1)",)),
    ("action_scale=1.0e+19", ("action_scale must lie in (0, 1000]",)),
])
def test_learner_config_numbers_are_checked_at_construction(tmp_path, capsys, item, needles):
    out = tmp_path / "run"
    from learners import pg_common, ppo

    assert pg_common.main(["--config", str(CONFIGS / "ppo_synthetic.yaml"), "--set", item,
                           "--out-dir", str(out)], ppo.PPOUpdate(), "ppo") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and not out.exists(), err
    assert all(n in err for n in needles), err


def test_sweep_refuses_a_huge_seed_before_training(tmp_path, capsys):
    """``sweep --seeds 10**23`` failed after training had started; it is now refused while the
    seeds' configs are built, before ``--out`` exists."""
    one_line_error(capsys, ["sweep", "--config", CONFIGS / "ppo_synthetic.yaml", "--seeds",
                            str(10**23), "--out", tmp_path / "sweep"],
                   "PGConfig.seed must lie in [0, 4294967295]", str(10**23))
    one_line_error(capsys, ["sweep", "--config", CONFIGS / "ppo_synthetic.yaml", "--seeds", "1",
                            "--retries", str(10**12), "--out", tmp_path / "sweep"], "--retries")
    assert not (tmp_path / "sweep").exists()


def test_save_policy_of_a_small_net_still_loads(tmp_path):
    """The meta-device shape check accepts what ``save_policy`` writes."""
    from trackenv.policy.covariance_network import load_policy

    net = CovarianceNet(SMALL_NET)
    save_policy(tmp_path / "p.pt", net)
    back = load_policy(tmp_path / "p.pt")
    assert back.config == SMALL_NET and all(
        torch.equal(a, b) for a, b in zip(back.state_dict().values(), net.state_dict().values(),
                                          strict=True))


def test_a_bad_action_scale_in_an_init_policy_is_one_line(tmp_path, capsys):
    """``learners.ppo --init-policy FILE`` read the file's ``action_scale`` with ``float()``: a
    list was a traceback; now the value is checked (and the run folder left as it was)."""
    from learners import pg_common, ppo

    payload = _covariance_payload()
    payload["action_scale"] = [2.0]
    init = tmp_path / "init.pt"
    torch.save(payload, init)
    out = tmp_path / "run"
    out.mkdir()
    (out / "best_policy.pt").write_bytes(b"the user's previous run")
    before = md5_tree(out)
    assert pg_common.main(["--config", str(CONFIGS / "ppo_synthetic.yaml"), "--init-policy",
                           str(init), "--set", "data.synth_sequences=1", "data.synth_frames=20",
                           "data.synth_val_sequences=1", "--out-dir", str(out)],
                          ppo.PPOUpdate(), "ppo") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{init}: action_scale must be a number in (0, 1000] ([2.0])" in err
    assert md5_tree(out) == before


@pytest.mark.parametrize("name, needle", [
    ("ScriptRaises", "the actor raised"),
    ("ScriptWrongShape", "action of shape (1, 2, 3, 3), expected (B, C, D, 10)"),
    ("ScriptOverwrites", "changed the observation's 'det_mask'"),
    ("ScriptOutOfMemory", "the actor raised RuntimeError"),
])
def test_misbehaving_torchscript_policies_are_one_line_naming_the_file(tmp_path, name, needle):
    """A scripted policy as ``--policy FILE`` runs it (built here without the file loader, which
    the opt-in for code files guards): raising, a wrong shape, an overwritten observation key or
    running out of memory is one line naming the file."""
    import warnings

    import safety_actors
    from tensordict import TensorDict

    from trackenv.policy.actors import Actor, _ScriptActor

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        module = torch.jit.script(getattr(safety_actors, name)())
    path = tmp_path / f"{name}.pt"
    actor = Actor(_ScriptActor(module, path), str(path))
    obs = TensorDict(score=torch.rand(1, 2, 3), det_mask=torch.ones(1, 2, 3, dtype=torch.bool),
                     batch_size=[1])
    with pytest.raises(ValueError) as err:
        actor(obs)
    assert str(err.value).startswith(f"{path}: ") and needle in str(err.value)
    assert "\n" not in str(err.value)
