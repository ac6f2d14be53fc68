"""Environment speed against the tracker it wraps, in one run (one step = one env-frame).

Random actions (drawn beforehand, ``_POOL``), no gradients, torch's default threads unless
``--threads``. Prints, on the
V2V4Real files (``--data-root``, split ``--split``; default the test split, as issue 15 asks):

- ``tracker``: ``trackenv track``'s tracker
  (:func:`trackenv.envs.tracking_runs.track_sequences`, one sequence at a time, the CLI's
  default) in frames/s, against ``gym``: the gymnasium env
  (``gym.make("trackenv/V2V4Real-v0")``, ``reset`` after each truncation) in steps/s;
- ``tracker API``: the tracker's public calls on TensorDicts (``tracker.step`` and
  ``tracker.tracking_loss``), one env, the better of default threads and 1 thread: what the
  env's torch path (gradients) costs at least; the gym env runs the numpy path (no torch);
- ``tracker B=n``: :func:`trackenv.tracker.step` on ``n`` episodes side by side, the TorchRL
  env's (its windows, a fresh tracker each; frames/s, the better of default threads and 1
  thread), against ``torchrl B=n``: ``TrackEnv(batch_size=[n])`` through
  ``step_and_maybe_reset``;
- ``--threads-check``: each env again, default threads and 1 thread interleaved;
- ``--seeding batch``: the TorchRL env draws its episodes in one batch draw, as commits
  before issue 33 did (its default draws per environment, as gymnasium seeds): the same
  episodes as such a commit's, for a like-for-like comparison with it.

Each figure is the best of ``--repeats``, the figures of one ratio measured round by round
(interleaved: the machine is shared). ``--profile`` then profiles the gym env and prints where
an env step's time goes.

    .venv/bin/python -m bench.env_speed --data-root ../shared/data/v2v4real
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import time
from pathlib import Path

import gymnasium as gym
import torch

import trackenv.envs  # noqa: F401  (registers the ids)
from trackenv import tracker
from trackenv.data.v2v4real import read_seqmap
from trackenv.envs import functional as core
from trackenv.envs.torchrl_env import TrackEnv
from trackenv.envs.tracking_runs import track_sequences

# random actions are drawn before the timing (a pool cycled through): drawing B x C x D x 10
# numbers on torch's thread pool each step is the policy's cost, and on a loaded machine it
# oversubscribes the cores as much as any small op does
_POOL = 8


def _tracker_rate(root: Path, split: str) -> float:
    folders = [root / "detections" / "pointpillars" / split / c for c in ("ego", "1")]
    seqmap = read_seqmap(root / "labels" / split / "seqmap.txt")
    run = track_sequences(folders, seqmap, tracker.TrackerConfig.preset("dmstrack"), batch=False)
    return run.frames_per_second


def gym_rate(env, steps: int) -> float:
    """Steps/s of a gymnasium env under random actions (a pool drawn before the timing),
    resetting after each truncation."""
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(_POOL)]
    start = time.perf_counter()
    for k in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[k % _POOL])
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def _batched_tracker_rate(data: core.TrackData, batch: int, steps: int, window: int) -> float:
    """``tracker.step`` on ``batch`` episodes side by side, the TorchRL env's (``window``
    frames at random starts, drawn as its resets draw them; a fresh tracker for each, drawn and
    made inside the timing as the env's resets are), random residuals: the work a TorchRL env
    of that batch wraps."""
    cfg = tracker.TrackerConfig.preset("dmstrack")
    gen = torch.Generator().manual_seed(0)
    c, d = data.num_cavs, data.max_detections
    pool = [2.0 * (2 * torch.rand(batch, c, d, 10, generator=gen) - 1) for _ in range(_POOL)]
    gen = torch.Generator().manual_seed(0)  # the env's draws (TrackEnv(seed=0))
    start = time.perf_counter()
    with torch.no_grad():
        for t in range(steps):
            if t % window == 0:
                episodes = core.sample_episodes(data, batch, window=window, generator=gen)
                state = tracker.init_state(batch, cfg)
            seq, frame = episodes["seq"], episodes["start"] + t % window
            state, _ = tracker.step(state, data.boxes[seq, frame], data.score[seq, frame],
                                    data.det_mask[seq, frame], cfg, residuals=pool[t % _POOL])
    return batch * steps / (time.perf_counter() - start)


def _tracker_api_rate(data: core.TrackData, steps: int) -> float:
    """One sequence's frames through the tracker's public TensorDict calls, ``tracker.step``
    and ``tracker.tracking_loss`` (the reward), B = 1: the floor of an env step on the torch
    path."""
    cfg = tracker.TrackerConfig.preset("dmstrack")
    gen = torch.Generator().manual_seed(0)
    state = tracker.init_state(1, cfg)
    c, d = data.num_cavs, data.max_detections
    pool = [2.0 * (2 * torch.rand(1, c, d, 10, generator=gen) - 1) for _ in range(_POOL)]
    start = time.perf_counter()
    with torch.no_grad():
        for t in range(steps):
            i, f = 0, t % int(data.length[0])
            if f == 0:
                state = tracker.init_state(1, cfg)
            s = pool[t % _POOL]
            state, out = tracker.step(state, data.boxes[i, f][None], data.score[i, f][None],
                                      data.det_mask[i, f][None], cfg, residuals=s,
                                      extra={"row": data.row[i, f][None]})
            tracker.tracking_loss(out, data.gt_boxes[i, f][None], data.gt_mask[i, f][None])
    return steps / (time.perf_counter() - start)


def _torchrl_rate(env: TrackEnv, steps: int) -> float:
    td = env.reset()
    torch.manual_seed(0)
    actions = [env.action_spec.rand() for _ in range(_POOL)]
    start = time.perf_counter()
    with torch.no_grad():
        for k in range(steps):
            td["action"] = actions[k % _POOL]
            _, td = env.step_and_maybe_reset(td)
    return env.batch_size[0] * steps / (time.perf_counter() - start)


def _best(fn, repeats: int, threads: int | None = None) -> float:
    default = torch.get_num_threads()
    rates = []
    for _ in range(repeats):
        if threads is not None:
            torch.set_num_threads(threads)
        try:
            rates.append(fn())
        finally:
            torch.set_num_threads(default)
    return max(rates)


def _interleaved(cases: dict, repeats: int) -> dict[str, float]:
    """The best rate of each case ``name: (fn, threads)`` (threads None: the default), the
    cases run round by round, so that a change of the machine's load hits them alike."""
    rates: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeats):
        for name, (fn, threads) in cases.items():
            rates[name].append(_best(fn, 1, threads))
    return {name: max(values) for name, values in rates.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", type=Path, required=True, help="V2V4Real folder")
    parser.add_argument("--split", default="test")
    parser.add_argument("--batch", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--steps", type=int, default=400, help="gym env steps per measurement")
    parser.add_argument("--batched-steps", type=int, default=40,
                        help="batched calls per measurement (tracker and TorchRL env)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--threads-check", action="store_true",
                        help="also each env with 1 thread, interleaved with default threads")
    parser.add_argument("--profile", action="store_true", help="profile the gym env's steps")
    parser.add_argument("--seeding", choices=("gymnasium", "batch"), default="gymnasium",
                        help="the TorchRL env's episode draws (TrackEnv(seeding=)): its default, "
                             "or 'batch', the draws of commits before issue 33 (the same "
                             "episodes as theirs, for a like-for-like comparison)")
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    print(f"torch threads {torch.get_num_threads()}, load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}", flush=True)
    gym_env = gym.make("trackenv/V2V4Real-v0", data_root=args.data_root, split=args.split)
    data = gym_env.unwrapped.data
    api = lambda: _tracker_api_rate(data, args.steps)  # noqa: E731
    best = _interleaved({
        "tracker": (lambda: _tracker_rate(args.data_root, args.split), None),
        "gym": (lambda: gym_rate(gym_env, args.steps), None),
        "api": (api, None), "api 1": (api, 1)}, args.repeats)
    tracker_fps, gym_sps = best["tracker"], best["gym"]
    api_fps = max(best["api"], best["api 1"])
    print(f"tracker     : {tracker_fps:8.1f} frames/s ({args.split} split, one sequence at a "
          f"time)\ngym         : {gym_sps:8.1f} steps/s  ratio {gym_sps / tracker_fps:.2f}\n"
          f"tracker API : {api_fps:8.1f} frames/s (tracker.step + tracking_loss on TensorDicts, "
          f"B=1; ratio {api_fps / tracker_fps:.2f}: the torch path's calls)", flush=True)
    envs = {b: TrackEnv(batch_size=[b], data=data, seed=0, seeding=args.seeding)
            for b in args.batch}
    for b, env in envs.items():
        run = lambda b=b, w=env.config.window: _batched_tracker_rate(  # noqa: E731
            data, b, args.batched_steps, w)
        best = _interleaved({"tracker": (run, None), "tracker 1": (run, 1),
                             "torchrl": (lambda env=env: _torchrl_rate(env, args.batched_steps),
                                         None)}, args.repeats)
        # the tracker at its best: default threads or 1 thread
        trk, rl = max(best["tracker"], best["tracker 1"]), best["torchrl"]
        print(f"tracker B={b:<3d}: {trk:8.1f} frames/s\ntorchrl B={b:<3d}: {rl:8.1f} steps/s  "
              f"ratio {rl / trk:.2f}", flush=True)
    if args.threads_check:
        _threads_check(gym_env, envs, args)
    if args.profile:
        _profile(gym_env, args.steps)
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


def _threads_check(gym_env, envs, args) -> None:
    """Default threads and 1 thread, interleaved round by round (best of the rounds)."""
    cases = {"gym": lambda: gym_rate(gym_env, args.steps)}
    cases.update({f"torchrl B={b}": (lambda env=env: _torchrl_rate(env, args.batched_steps))
                  for b, env in envs.items()})
    for name, fn in cases.items():
        default, single = [], []
        for _ in range(args.repeats):
            default.append(_best(fn, 1))
            single.append(_best(fn, 1, threads=1))
        print(f"threads {name:12s}: default ({torch.get_num_threads()}) {max(default):8.1f}, "
              f"1 thread {max(single):8.1f} steps/s  ratio {max(default) / max(single):.2f}",
              flush=True)


def _profile(env, steps: int, top: int = 14) -> None:
    profiler = cProfile.Profile()
    profiler.runcall(gym_rate, env, steps)
    stats = pstats.Stats(profiler)
    total = stats.total_tt
    print(f"profile, gym env: {1e6 * total / steps:.0f} us per step (profiled); by own time:")
    rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:top]
    for (path, line, name), (_, _, own, cum, _) in rows:
        print(f"  {1e6 * own / steps:7.1f} us/step own {1e6 * cum / steps:7.1f} cum "
              f"{100 * own / total:5.1f}%  {Path(path).name}:{line}({name})")
    print("by cumulative time (trackenv functions):")
    rows = sorted(((k, v) for k, v in stats.stats.items() if "trackenv" in k[0]),
                  key=lambda kv: -kv[1][3])[:top]
    for (path, line, name), (_, _, _, cum, _) in rows:
        print(f"  {1e6 * cum / steps:7.1f} us/step  {Path(path).name}:{line}({name})")


if __name__ == "__main__":
    raise SystemExit(main())
