"""``trackenv track``: track detection folders and write one result file per sequence.

One ``--detections`` folder is single-sensor AB3DMOT (default preset ``ab3dmot``); several are the
multi-sensor KF, receiver first (default preset ``dmstrack``). The sequence map is ``--seqmap``,
else :func:`trackenv.envs.tracking_runs.find_seqmap` of the first folder (``FOLDER/seqmap.txt``, or
``ROOT/labels/SPLIT/seqmap.txt`` for ``ROOT/detections/DETECTOR/SPLIT[/CAV]``). Printed: frames,
tracking frames/s (data loaded beforehand), total time, and the communication cost (mean MB per
frame sent by the non-receiver CAVs: 7 float32 per box, 17 with covariance). The first run after
an install or an update compiles the numba kernels first, and says so once on stderr
(:mod:`trackenv.commands.numba_notice`; its frames/s include the compilation).

With no ``--detections`` the command tracks a synthetic data set: ``--data DIR`` (written by
``trackenv synth``), or, with no data argument at all, the default synthetic scenario generated on
the fly (the package's embedded default, no files needed); it then also evaluates the tracks
against the scenario's labels and prints the metrics table (``reference`` and ``strict``).
``--covariance oracle`` (synthetic data only) gives each detection its true noise std as ``R``
and ``P0`` (:func:`trackenv.data.synthetic.oracle_residuals`) instead of the preset's constants.
``--save-covariance`` also writes each box's position covariance (:mod:`.covariance`).

The sequence map's last column is a last frame (V2V4Real) or a frame count (KITTI):
``--seqmap-last`` (default ``auto``, :mod:`trackenv.data.seqmap`); only the frames a sequence
has are tracked and written. ``--dataset kitti|nuscenes`` (the class table), ``--category``
(each class with AB3DMOT's settings for ``--detector``, ids continuing, into ``OUT/<category>/``
when there are several) and the rule between ``--config`` and ``--category``:
:mod:`trackenv.commands.track_classes`. Each run prints the folder it wrote and the ids it
created. ``--poses DIR`` (one plain, oxts or 4x4 pose-matrix file per sequence,
:mod:`trackenv.data.poses`) with ``--axes`` compensates the receiver's motion
(:mod:`trackenv.geometry.ego_motion`).

``--ray-workers W`` spreads the sequences (in groups of ``--num-envs``, else one at a time)
over ``W`` Ray tasks (:func:`trackenv.commands.ray_runs.track_on_ray`; a local Ray instance, or
``--ray-address``); the result files are those of the local run.

The work is done by :func:`track_to_folder`; :func:`run` only parses (options are added in
:func:`add_arguments` and turned into arguments of the functions below).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from tqdm import tqdm

from trackenv.commands.numba_notice import announce_compilation
from trackenv.commands.output_folders import atomic_folder, check_out
from trackenv.commands.run_config import PRESETS, load_run_config
from trackenv.commands.send_track import add_send_arguments, send_folders, send_summary
from trackenv.commands.track_classes import add_class_arguments, category_folders, class_configs
from trackenv.data.class_presets import class_type, describe_settings
from trackenv.data.poses import AXES, load_pose_folder
from trackenv.data.seqmap import SEQMAP_LAST, resolve_seqmap
from trackenv.data.v2v4real import TYPE_NAMES, read_seqmap, write_tracking
from trackenv.data.v2v_link import LOSS_MODELS, LinkConfig
from trackenv.envs.tracking_runs import TrackingRun, find_seqmap, track_sequences
from trackenv.geometry.ego_motion import relative_motion
from trackenv.metrics.result_checks import check_finite_table
from trackenv.tracker import TrackerConfig

HELP = "track detections and write one result file per sequence (evaluation format)"
COVARIANCES = ("constant", "oracle")
PROGRESS_DELAY_S = 1.0  # the progress bar appears only on runs longer than this
PROGRESS_REFRESH_S = 0.5  # and refreshes at most this often (log files stay short)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--detections", nargs="+", metavar="DIR", default=None,
                        help="detection folders (NNNN.txt), one per CAV, the receiver first")
    parser.add_argument("--data", metavar="DIR", default=None,
                        help="synthetic data set (trackenv synth); tracked and evaluated")
    parser.add_argument("--split", default="test", help="split of --data (default: test)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the V2V link's draws and of the default synthetic"
                             " scenario (no data argument)")
    link = parser.add_argument_group(
        "V2V link (every CAV after the receiver; trackenv.data.v2v_link)")
    link.add_argument("--latency-ms", type=float, default=None, metavar="MS",
                      help="message latency (ms; at the data's 10 Hz, ceil(MS / 100) frames)")
    link.add_argument("--jitter-ms", type=float, default=None, metavar="MS",
                      help="mean of an exponential extra delay per message (ms)")
    link.add_argument("--packet-loss", type=float, default=None, metavar="P",
                      help="probability that a message is lost")
    link.add_argument("--loss-model", choices=LOSS_MODELS, default=None,
                      help="bernoulli (independent) or gilbert_elliott (bursts)")
    link.add_argument("--burst-length", type=float, default=None, metavar="N",
                      help="gilbert_elliott: mean messages lost in a burst")
    parser.add_argument("--out", metavar="DIR", default=None, help="folder for the result files")
    parser.add_argument("--preset", choices=PRESETS, default=None,
                        help="tracker preset (default: ab3dmot for one folder, dmstrack for more)")
    parser.add_argument("--seqmap", metavar="FILE", default=None,
                        help="sequence map (default: seqmap.txt of the folder, or of the labels"
                             " of the same split)")
    parser.add_argument("--seqmap-last", choices=SEQMAP_LAST, default="auto",
                        help="the map's last column: inclusive (the last frame, V2V4Real),"
                             " count (the number of frames, KITTI), auto (from the files)")
    add_class_arguments(parser)
    parser.add_argument("--poses", metavar="DIR", default=None,
                        help="receiver poses, DIR/NNNN.txt per sequence (frame x y z yaw, KITTI"
                             " oxts, or a 4x4 pose matrix per line, 16 or 12 numbers;"
                             " DIR/NNNN.json: AB3DMOT's nuScenes list of 4x4 matrices):"
                             " ego-motion compensation")
    parser.add_argument("--axes", choices=AXES, default=None,
                        help="axes of the box files for --poses: kitti (camera) or v2v4real"
                             " (LiDAR with y, z swapped; trackenv synth, the default for --data)")
    parser.add_argument("--batch", action="store_true",
                        help="track all sequences as one batch (same results, faster)")
    parser.add_argument("--num-envs", type=int, default=None, metavar="N",
                        help="track N sequences at a time as one batch of N environments"
                             " (vectorized evaluation; same results)")
    parser.add_argument("--ray-workers", type=int, default=None, metavar="W",
                        help="spread the sequences (groups of --num-envs) over W Ray tasks"
                             " (same result files; trackenv.commands.ray_runs)")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="with --ray-workers: join this Ray cluster (auto, ray://HOST:PORT);"
                             " default: a local instance")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="YAML: tracker preset, overrides of its fields, optional policy"
                             " checkpoint (replaces --preset; --policy overrides its policy)")
    parser.add_argument("--policy", metavar="FILE", default=None,
                        help="the actor giving each detection's covariance residuals (preset"
                             " dmstrack): a trackenv covariance or life-cycle policy checkpoint"
                             " or, with --trust-code, a TorchScript archive (forward(obs:"
                             " Dict[str, Tensor]) -> action; trackenv.policy.actors)")
    parser.add_argument("--trust-code", action="store_true",
                        help="allow a --policy TorchScript archive: it is code, which runs when"
                             " it loads and can read and write any file you can (pass it only"
                             " for files you trust; the run config's trust_code: true)")
    parser.add_argument("--policy-module", metavar="PKG.MODULE:FACTORY", default=None,
                        help="instead of --policy: a Python callable returning a TensorDict ->"
                             " TensorDict actor (TensorDictModule, ProbabilisticActor)")
    parser.add_argument("--policy-weights", metavar="FILE", default=None,
                        help="state dict of the --policy-module actor (torch.save of"
                             " actor.state_dict(); read with weights_only=True)")
    parser.add_argument("--covariance", choices=COVARIANCES, default="constant",
                        help="constant (the preset's R and P0) or oracle: each detection's true"
                             " noise std as R and P0 (synthetic data only; preset dmstrack)")
    parser.add_argument("--save-covariance", action="store_true",
                        help="also write NNNN.npz beside each result file: frame, track_id and"
                             " P_xz (N, 2, 2), each box's ground-plane position covariance"
                             " (drawn by trackenv plot; constant covariance only)")
    add_send_arguments(parser)


def default_preset(num_folders: int) -> str:
    return "ab3dmot" if num_folders == 1 else "dmstrack"


def tracker_config(preset: str | None, num_folders: int) -> TrackerConfig:
    return TrackerConfig.preset(preset or default_preset(num_folders))


def load_seqmap(seqmap, folders, last: str = "auto"):
    """``(entries, convention, path)`` of ``--seqmap`` (default: :func:`find_seqmap` of the
    first folder) in convention ``last`` (``auto``: from the files of ``folders``)."""
    path = seqmap if seqmap is not None else find_seqmap(folders[0])
    entries, convention = resolve_seqmap(path, last, folders)
    return entries, convention, path


def ego_motions(poses, seqmap, axes: str | None):
    """``{name: (T, 5)}`` receiver motion from the pose folder ``poses`` (None: no poses)."""
    if poses is None:
        if axes is not None:
            raise ValueError("--axes needs --poses")
        return None
    if axes is None:
        raise ValueError("--poses needs --axes kitti|v2v4real (the box files' axes)")
    return {name: relative_motion(p, axes)
            for name, p in load_pose_folder(poses, seqmap, axes).items()}


def load_policy_actor(args: argparse.Namespace, policy: str | None, *, trust_code: bool = False):
    """The outside policy of ``--policy FILE`` (or the run config's ``policy``; a TorchScript
    archive only with ``trust_code``) or ``--policy-module SPEC`` with ``--policy-weights``
    (:func:`trackenv.policy.actors.load_actor`); None without one."""
    module = getattr(args, "policy_module", None)
    weights = getattr(args, "policy_weights", None)
    if module is not None and args.policy is not None:
        raise ValueError("--policy and --policy-module are exclusive")
    if weights is not None and module is None:
        raise ValueError("--policy-weights needs --policy-module")
    if module is None and policy is None:
        return None
    from trackenv.policy.actors import load_actor  # torch and tensordict: with a policy only

    if module is not None:
        return load_actor(module, weights, factory=True)
    return load_actor(policy, factory=False, trust_code=trust_code)


def config_for(config: TrackerConfig, actor):
    """What a run tracks behind: ``config``, or with an ``actor`` the env configuration it runs
    behind (:func:`trackenv.policy.actors.actor_config`)."""
    if actor is None:
        return config
    from trackenv.policy.actors import actor_config

    return actor_config(actor, config)


def track_to_folder(folders, out, config, seqmap, *, batch: bool = False,
                    num_envs: int | None = None, residual_fn=None,
                    progress: bool = True, types=None, ego=None, links=None,
                    link_seed: int = 0, policy=None) -> TrackingRun:
    """Track ``folders`` over ``seqmap`` (entries) and write ``out/NNNN.txt`` for every sequence
    into a fresh folder swapped in at the end
    (:func:`trackenv.commands.output_folders.atomic_folder`; ``config`` (a tracker or env
    configuration), ``policy``, ``types``, ``ego``, ``links``: see
    :func:`trackenv.envs.tracking_runs.track_sequences`)."""
    result = run_tracking(folders, config, seqmap, batch=batch, num_envs=num_envs,
                          residual_fn=residual_fn, progress=progress, types=types, ego=ego,
                          links=links, link_seed=link_seed, policy=policy)
    with atomic_folder(out, command="track") as tmp:
        write_results(tmp, seqmap, result)
    return result


def write_results(folder: Path, seqmap, result: TrackingRun) -> None:
    """``folder/NNNN.txt`` for every sequence of ``seqmap`` (the folder is made)."""
    folder.mkdir(parents=True, exist_ok=True)
    for entry in seqmap:
        check_finite_table(entry.name, result.tables[entry.name])
        write_tracking(folder / f"{entry.name}.txt", result.tables[entry.name])


def run_tracking(folders, config, seqmap, *, progress: bool = True, **options) -> TrackingRun:
    """:func:`trackenv.envs.tracking_runs.track_sequences` with a progress bar on stderr."""
    total = sum(entry.num_frames for entry in seqmap)
    with tqdm(total=total, unit="frame", file=sys.stderr, delay=PROGRESS_DELAY_S,
              mininterval=PROGRESS_REFRESH_S, disable=not progress) as bar:
        return track_sequences(folders, seqmap, config, progress=bar.update, **options)


def summary(result: TrackingRun) -> str:
    return (
        f"frames: {result.frames}\n"
        f"tracking: {result.frames_per_second:.1f} frames/s ({result.seconds:.2f} s,"
        f" data loaded beforehand in {result.load_seconds:.2f} s)\n"
        f"communication: {result.comm_mb:.6f} MB/frame (boxes),"
        f" {result.comm_mb_covariance:.6f} MB/frame (boxes + covariance)"
    )


def synthetic_folders(data, split: str) -> tuple[list[Path], Path]:
    """Detection folders (receiver first) and labels folder of a ``trackenv synth`` data set."""
    from trackenv.data.synthetic import load_scenario

    scenario = load_scenario(data, split=split)
    det = Path(data) / "detections" / split
    return [det / name for name in scenario.cav_names], Path(data) / "labels" / split


def write_default_scenario(out, *, seed: int) -> Path:
    """Generate the default synthetic scenario (test split) under ``out``."""
    from trackenv.data.synthetic import SynthConfig, generate, write_scenario

    return write_scenario(generate(SynthConfig.default(), seed=seed, split="test"), out)


def evaluate_and_print(out, labels) -> None:
    """The metrics table of ``out`` against ``labels``; each protocol's result ``warnings`` as
    ``trackenv track: warning:`` lines on stderr (once each)."""
    from trackenv.metrics import evaluate_folders, format_table
    from trackenv.metrics.result_checks import height_rule_note

    results = {p: evaluate_folders(out, labels, protocol=p) for p in ("reference", "strict")}
    for line in dict.fromkeys(w for r in results.values() for w in r["warnings"]):
        print(f"trackenv track: warning: {line}", file=sys.stderr)
    print(format_table(results))  # one table: the rows share the column widths
    for note in filter(None, map(height_rule_note, results.values())):
        print(note)


def run(args: argparse.Namespace) -> int:
    with announce_compilation("trackenv track"):  # a cold numba cache: said once on stderr
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    if args.detections is None:
        with tempfile.TemporaryDirectory(prefix="trackenv-") as tmp:
            data = args.data
            if data is None:
                data = write_default_scenario(Path(tmp) / "data", seed=args.seed)
                print(f"default synthetic scenario (seed {args.seed}) in {data}")
            folders, labels = synthetic_folders(data, args.split)
            args.detections = [str(f) for f in folders]
            if args.seqmap is None and args.seqmap_last == "auto":
                args.seqmap_last = "inclusive"  # trackenv synth's own map: last frames
            args.seqmap = args.seqmap or str(labels / "seqmap.txt")
            args.out = str(Path(tmp) / "tracks") if args.out is None else args.out
            if args.poses is not None:
                args.axes = args.axes or "v2v4real"
            oracle = oracle_fn(data, args) if args.covariance == "oracle" else None
            status = track_folders(args, oracle=oracle)
            evaluate_and_print(args.out, labels)
            return status
    if args.data is not None:
        raise ValueError("--data and --detections are exclusive")
    if args.covariance == "oracle":
        raise ValueError("--covariance oracle needs synthetic data (--data DIR or no data"
                         " argument): detection files carry no true noise")
    return track_folders(args)


def oracle_fn(data, args: argparse.Namespace):
    """The oracle residuals of a synthetic data set, for the sequences of ``args.seqmap`` tracked
    as one batch (:func:`trackenv.data.synthetic.oracle_residual_fn`)."""
    from trackenv.data.synthetic import load_scenario, oracle_residual_fn

    scenario = load_scenario(data, split=args.split)
    if [e.name for e in read_seqmap(args.seqmap)] != [e.name for e in scenario.seqmap]:
        raise ValueError("--covariance oracle needs the data set's own sequence map")
    return oracle_residual_fn(scenario)


_LINK_FLAGS = ("latency_ms", "jitter_ms", "packet_loss", "loss_model", "burst_length")


def cli_links(args: argparse.Namespace, num_cavs: int, links):
    """The links of the ``--latency-ms`` ... flags (one for every CAV after the receiver), which
    replace a run config's; else ``links``."""
    given = {k: getattr(args, k) for k in _LINK_FLAGS if getattr(args, k, None) is not None}
    if not given:
        return links
    if num_cavs < 2:
        raise ValueError("the V2V link flags need at least two --detections folders")
    return (LinkConfig(**given),) * (num_cavs - 1)


def track_folders(args: argparse.Namespace, *, oracle=None) -> int:
    if args.out is None:
        raise ValueError("--out DIR is required")
    preset, policy, links, overrides, classes = args.preset, args.policy, None, None, None
    trusted = bool(getattr(args, "trust_code", False))
    if args.config is not None:
        if preset is not None:
            raise ValueError("--config and --preset are exclusive (the config names its preset)")
        run_config = load_run_config(args.config)
        config, preset = run_config.tracker_config(), run_config.preset
        policy = policy if policy is not None else run_config.policy
        trusted = trusted or run_config.trust_code
        links, overrides = run_config.links(len(args.detections)), run_config.overrides
        classes = run_config.classes
    else:
        config = tracker_config(preset, len(args.detections))
    runs = class_configs(args, config, overrides, classes)
    every_folder = [f for c, _ in runs for f in category_folders(args.detections, c, args.dataset)]
    seqmap_path = args.seqmap if args.seqmap is not None else find_seqmap(every_folder[0])
    check_out(args.out, [*every_folder, args.data, args.poses], command="track",
              files=[seqmap_path, args.config, policy, getattr(args, "policy_weights", None)])
    seqmap, convention, seqmap_path = load_seqmap(seqmap_path, every_folder, args.seqmap_last)
    ego = ego_motions(args.poses, seqmap, args.axes)
    links = cli_links(args, len(args.detections), links)
    if getattr(args, "send", None) is not None:  # the CAVs choose what to send (send_track)
        print(send_summary(args, send_folders(args, config, seqmap, links=links, ego=ego,
                                              oracle=oracle)))
        return 0
    actor = load_policy_actor(args, policy, trust_code=trusted)
    if actor is not None:
        if oracle is not None:
            raise ValueError("--covariance oracle and --policy are exclusive")
        if (preset or default_preset(len(args.detections))) != "dmstrack":
            raise ValueError("--policy needs the dmstrack preset")
    if oracle is not None and (preset or default_preset(len(args.detections))) != "dmstrack":
        raise ValueError("--covariance oracle needs the dmstrack preset")
    if oracle is not None and args.category is not None:
        raise ValueError("--covariance oracle and --category are exclusive")
    if args.num_envs is not None and (args.batch or oracle is not None):
        raise ValueError("--num-envs excludes --batch and --covariance oracle (one batch)")
    if args.ray_workers is not None:
        if (args.batch or oracle is not None or links is not None or ego is not None
                or args.category is not None or args.save_covariance
                or args.dataset != "kitti"):
            raise ValueError("--ray-workers excludes --batch, --covariance oracle, the link,"
                             " --poses, --category, --save-covariance and --dataset nuscenes")
        if getattr(args, "policy_module", None) is not None:
            raise ValueError("--ray-workers takes a --policy file, not --policy-module (the"
                             " module would have to import on every worker)")
        print(summary(track_to_folder_ray(args, config, seqmap, policy, trust_code=trusted)))
        return 0
    if args.save_covariance and (actor is not None or oracle is not None or links is not None
                                 or ego is not None or args.category is not None):
        raise ValueError("--save-covariance needs the constant covariance and a plain run (no"
                         " --policy, --covariance oracle, link, --poses or --category)")
    track_classes(args, runs, seqmap, oracle=oracle, ego=ego, links=links, actor=actor)
    print(f"sequence map: {seqmap_path}, last column read as {convention}"
          + (" (detected)" if args.seqmap_last == "auto" else ""))
    return 0


def track_classes(args: argparse.Namespace, runs, seqmap, *, oracle, ego, links, actor) -> None:
    """Track each run of :func:`class_configs` in turn (ids continuing: AB3DMOT's one counter),
    all into one fresh ``--out`` swapped in at the end; print where each wrote and the ids it
    created."""
    first_id = next_id = runs[0][1].first_id
    several = len(runs) > 1
    with atomic_folder(args.out, command="track") as tmp:  # the whole run, every class, or nothing
        for category, cfg in runs:
            out, written = (tmp / category, Path(args.out) / category) if several else (
                tmp, Path(args.out))
            # the oracle indexes the sequences of one batch
            result = run_tracking(category_folders(args.detections, category, args.dataset),
                                  config_for(cfg.replace(first_id=next_id), actor), seqmap,
                                  batch=args.batch or oracle is not None,
                                  num_envs=args.num_envs, residual_fn=oracle, ego=ego,
                                  links=links, link_seed=args.seed, policy=actor,
                                  types=None if category is None else [
                                      class_type(category, args.dataset)],
                                  type_names=TYPE_NAMES[args.dataset])
            write_results(out, seqmap, result)
            if args.save_covariance:
                from trackenv.commands.covariance import write_covariances

                write_covariances(out, args.detections, seqmap, cfg, result.tables)
            where = f"{written}, ids from {next_id} ({result.ids_used} created)"
            if category is not None:
                print(f"category {category}: {where}; {describe_settings(cfg)}")
            print(summary(result))
            if category is None:
                print(f"results: {where}")
            next_id += result.ids_used
    if several:
        print(f"ids: {next_id - first_id} created over {len(runs)} classes, from {first_id}"
              f" (one counter, in the order {' '.join(c for c, _ in runs)})")


def track_to_folder_ray(args: argparse.Namespace, config: TrackerConfig, seqmap, policy, *,
                        trust_code: bool = False):
    """:func:`track_to_folder` with the sequences spread over ``--ray-workers`` Ray tasks (each
    loads ``policy``, a TorchScript archive only with ``trust_code``)."""
    from trackenv.commands.ray_runs import track_on_ray

    result = track_on_ray(args.detections, list(seqmap), config, workers=args.ray_workers,
                          num_envs=args.num_envs, policy=policy, address=args.ray_address,
                          trust_code=trust_code)
    with atomic_folder(args.out, command="track") as tmp:
        write_results(tmp, seqmap, result)
    return result
