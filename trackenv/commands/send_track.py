"""``trackenv track --send POLICY [--byte-budget BYTES]``: the CAVs after the receiver choose what
to send (the multi-agent env's frame step, :mod:`trackenv.envs.send_env`), the receiver tracks
what arrives, and the bytes sent per frame are printed beside the run's other numbers.

``POLICY``: ``all`` (every detection: the files of a plain ``trackenv track``), ``none`` (the
receiver alone), ``topk:K`` (each CAV's ``K`` highest-scored detections per frame),
``unseen:R`` (the detections with no receiver detection within ``R`` m in the receiver's
feedback; :func:`trackenv.envs.sending.send_policy`), or a sending-policy file
(:func:`trackenv.policy.send_network.load_send_policy`, e.g. ``checkpoints/*_send_mappo.pt``).
``--byte-budget BYTES``: at most that many bytes per CAV and frame (28 per box); past it the
highest-scored of the detections asked for are sent and the rest counted as dropped (printed);
a learned policy fills the budget with its own highest-logit detections.
The decision is made at capture; the V2V link flags (or a ``--config``'s ``link``) apply to what
was sent, ``--poses`` compensates the receiver's motion as in a plain run.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from trackenv.commands.output_folders import atomic_folder
from trackenv.data.v2v4real import load_detection_folders, write_tracking
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.send_env import send_data
from trackenv.envs.send_runs import SendRun, run_sending
from trackenv.envs.sending import BOX_BYTES, RULES, SendConfig, send_policy
from trackenv.envs.track_data import pad_detections
from trackenv.tracker import TrackerConfig

__all__ = ["add_send_arguments", "sending_policy", "send_folders", "send_summary"]


def add_send_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("sending (the CAVs choose what to send; issue 32)")
    group.add_argument("--send", metavar="POLICY", default=None,
                       help=f"what each CAV after the receiver sends: {', '.join(RULES)}, or a"
                            " sending-policy file (trackenv.policy.send_network)")
    group.add_argument("--byte-budget", type=int, default=None, metavar="BYTES",
                       help=f"with --send: at most BYTES per CAV and frame ({BOX_BYTES} per"
                            " box; the highest-scored asked-for boxes are sent)")


def sending_policy(spec: str, byte_budget: int | None = None):
    """The policy of ``--send``: a rule (:func:`trackenv.envs.sending.send_policy`) or, for an
    existing file, the deterministic learned policy it holds (under ``byte_budget``: its
    highest-logit boxes that fit, :func:`trackenv.policy.send_network.numpy_policy`)."""
    if Path(spec).is_file():
        from trackenv.policy.send_network import load_send_policy, numpy_policy

        boxes = None if byte_budget is None else byte_budget // BOX_BYTES
        return numpy_policy(load_send_policy(spec), boxes)
    return send_policy(spec)


def _check(args: argparse.Namespace, oracle) -> None:
    if len(args.detections) < 2:
        raise ValueError("--send needs at least two --detections folders (the receiver first)")
    clash = [flag for flag, on in (
        ("--policy", args.policy is not None or getattr(args, "policy_module", None)),
        ("--covariance oracle", oracle is not None), ("--category", args.category is not None),
        ("--ray-workers", args.ray_workers is not None),
        ("--save-covariance", args.save_covariance),
        ("--dataset nuscenes", args.dataset != "kitti")) if on]
    if clash:
        raise ValueError(f"--send excludes {', '.join(clash)}")


def send_folders(args: argparse.Namespace, config: TrackerConfig, seqmap, *, links, ego,
                 oracle=None) -> SendRun:
    """Track ``args.detections`` over ``seqmap`` with the ``--send`` policy and write
    ``args.out/NNNN.txt`` (a fresh folder swapped in at the end); ``links`` (None: perfect),
    ``ego`` (``{name: (T, 5)}`` or None) as :func:`trackenv.commands.track.track_folders`
    computed them."""
    _check(args, oracle)
    if args.byte_budget is not None and args.byte_budget < 0:
        raise ValueError(f"--byte-budget must be >= 0 ({args.byte_budget})")
    policy = sending_policy(args.send, args.byte_budget)
    loaded = load_detection_folders(list(args.detections), list(seqmap))
    data = pad_detections([(entry, loaded[entry.name]) for entry in seqmap])
    env, motions = EnvConfig(tracker=config), None
    if ego is not None:  # (N, T, 5), zero after a sequence's end
        t_max = data.det_mask.shape[1]
        motions = [ego[e.name] for e in seqmap]
        stacked = np.stack([np.pad(m, ((0, t_max - len(m)), (0, 0))) for m in motions])
        data = dataclasses.replace(data, receiver_motion=torch.from_numpy(stacked))
        env = dataclasses.replace(env, ego_motion=True)
    sd = send_data(data, env, links=links, link_seed=args.seed, motions=motions)
    size = args.num_envs if args.num_envs is not None else (len(seqmap) if args.batch else 1)
    result = run_sending(sd, policy, config=env, batch_size=size,
                         send_config=SendConfig(byte_budget=args.byte_budget))
    with atomic_folder(args.out, command="track") as tmp:
        tmp.mkdir(parents=True, exist_ok=True)
        for entry in seqmap:
            write_tracking(tmp / f"{entry.name}.txt", result.tables[entry.name])
    return result


def send_summary(args: argparse.Namespace, result: SendRun) -> str:
    budget = "none" if args.byte_budget is None else f"{args.byte_budget} B per CAV and frame"
    return (f"frames: {result.frames}\n"
            f"sending: {args.send} (budget {budget}): {result.bytes_per_frame:.1f} bytes/frame"
            f" sent ({result.sent} boxes; {result.requested} asked for, {result.dropped}"
            " dropped by the budget)")
