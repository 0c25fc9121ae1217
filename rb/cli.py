"""The ``rb`` command line: ``rb <command> [<subcommand>] [options]``; ``rb <command> --help`` documents each.

Building the parser imports neither MuJoCo nor JAX (each command imports what it needs), so that ``rb --help``
works where they cannot load; a command that needs MuJoCo first asks :func:`sim.gl_backend_problem`.
"""

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from rb import cli_assets
from rb.arguments import Parser, add_config_help, add_executor_options, bounded
from rb.config import apply_overrides, describe, load_config, shipped_config, split_overrides
from rbcore.errors import RbError, RenderError

if TYPE_CHECKING:
    from sim.grippers import GripperSpec
    from sim.task import Task


def _log(line: str) -> None:
    """A progress line of a command whose stdout is JSON: it goes to stderr."""
    print(line, file=sys.stderr, flush=True)


def _print_config(config, source: str) -> int:
    """``--config-help``: the resolved config, its fields and values, on stdout."""
    print(describe(config, source))
    return 0


def _generate_piles(args: argparse.Namespace, overrides: list[str]) -> int:
    from sim import pile_dataset

    config = apply_overrides(load_config(args.config or shipped_config("piles")), overrides)
    if args.config_help:
        return _print_config(config, args.config or "configs/piles.py")
    summary = pile_dataset.generate(
        Path(args.out), args.n, config, workers=args.workers, eval_fraction=args.eval_fraction
    )
    print(json.dumps(summary, indent=1))
    return 0


def _generate_labels(args: argparse.Namespace, overrides: list[str]) -> int:
    from rb import datagen

    config = apply_overrides(load_config(args.config or shipped_config(f"{args.sub}_data")), overrides)
    if args.config_help:
        return _print_config(config, args.config or f"configs/{args.sub}_data.py")
    summary = datagen.generate(Path(args.out), args.sub, config, executor=_executor(args))
    print(json.dumps(summary, indent=1))
    return 0


def _executor(args: argparse.Namespace):
    """The :class:`rb.executors.Executor` of ``--executor``, ``--workers`` and ``--ray-address``."""
    from rb import executors

    return executors.make(args.executor, args.workers, args.ray_address)


def _gripper(args: argparse.Namespace) -> "GripperSpec":
    """The :class:`sim.grippers.GripperSpec` of ``--gripper``: the name is resolved here, once, and passed on."""
    from sim import grippers

    return grippers.gripper(args.gripper)


def _task(args: argparse.Namespace) -> "Task":
    """The task of ``--task``, parsed before any other work, so that a bad one fails at once."""
    from sim import task

    return task.Task.parse(args.task)


def _task_scene(args: argparse.Namespace, spec: "Task", gripper: "GripperSpec"):
    from sim import task

    pile_dir = Path(args.piles) if args.piles else None
    return task.build_task_scene(spec, gripper, pile_dir=pile_dir)


def _pipeline_config(args: argparse.Namespace, gripper: "GripperSpec"):
    """The pipeline config of ``rb run`` / ``rb demo``; the scorers of a learned method are loaded (and checked)
    before any work."""
    from rb import pipeline, reorient_methods, selection

    reorient_methods.method(args.method)  # an unknown name: the registry's error, listing the known ones
    config = pipeline.default_config()
    if args.scorers:
        config.methods.reorientbot.scorers = args.scorers
    if reorient_methods.base_method(args.method) == "reorientbot":
        selection.load_scorers(gripper, str(config.methods.reorientbot.scorers))
        selection.warn_scorer_world(gripper, config)
    return config


def _run_pipeline(ts, args: argparse.Namespace, out: Path | None, config, folder: Path | None) -> int:
    """Runs the task, prints its result; the pictures go to ``out``, the trajectory and the video to ``folder``
    (None: not written)."""
    from rb import pipeline, video

    recorder = None if folder is None else video.Recorder()
    result = pipeline.run_task(ts, method=args.method, seed=args.seed, config=config, out=out, recorder=recorder)
    print(pipeline.format_results([result]))
    for p in result.pictures:
        print(f"wrote {p}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(pipeline.result_to_json(result), indent=1) + "\n")
    if folder is None or recorder is None:
        return 0
    trajectory = recorder.trajectory()._replace(task=str(ts.task), gripper=ts.gripper.name)
    print(f"wrote {trajectory.save(folder / video.TRAJECTORY_FILE)}")
    if not args.no_video:
        stem = folder / video.VIDEO_STEM
        clip = video.write_video(ts.world.model, trajectory, video.captions(result), stem, progress=True)
        if clip.path is not None:
            print(f"wrote {clip.path} ({clip.frames} frames, {clip.seconds:.1f} s)")
        if clip.note:
            print(f"note: {clip.note}", file=sys.stderr)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from sim import pictures

    spec, gripper = _task(args), _gripper(args)
    config = None if args.no_pipeline else _pipeline_config(args, gripper)
    ts = _task_scene(args, spec, gripper)
    print(pictures.summary(ts))
    written, problems = pictures.write_task_pictures(ts, Path(args.out))
    for p in written:
        print(f"wrote {p}")
    for msg in problems:
        print(f"note: {msg}", file=sys.stderr)
    if args.no_pipeline:
        return 0
    return _run_pipeline(ts, args, None if problems else Path(args.out), config, Path(args.out))


def _run(args: argparse.Namespace) -> int:
    spec, gripper = _task(args), _gripper(args)
    config = _pipeline_config(args, gripper)
    ts = _task_scene(args, spec, gripper)
    out = None if args.no_pictures else Path(args.out)
    return _run_pipeline(ts, args, out, config, out)


def _show(args: argparse.Namespace) -> int:
    from sim import pictures

    ts = _task_scene(args, _task(args), _gripper(args))
    print(pictures.summary(ts))
    written, problems = pictures.write_task_pictures(ts, Path(args.out), views=args.views)
    for p in written:
        print(f"wrote {p}")
    if problems:
        for msg in problems:
            print(f"error: {msg}", file=sys.stderr)
        return 2
    return 0


def _view(args: argparse.Namespace) -> int:
    import time

    from rb import viewer

    spec, gripper = _task(args), _gripper(args)
    files = viewer.result_files(Path(args.result)) if args.result else None
    viewer.require_viser()
    view = viewer.load_view(_task_scene(args, spec, gripper), files)
    served = viewer.serve(view, host=args.host, port=args.port)
    print(f"serving {view.ts.task} at {served.url} (Ctrl-C stops)", flush=True)
    try:
        while True:
            time.sleep(3600)
    finally:
        served.stop()


def _bench(args: argparse.Namespace, overrides: list[str]) -> int:
    from rb import bench

    return bench.main(args.what, args.options, overrides, list_only=args.list)


def _eval(args: argparse.Namespace, overrides: list[str]) -> int:
    from rb import eval_settings, eval_tasks, evaluation, pipeline
    from sim import grippers

    config = apply_overrides(pipeline.default_config(), overrides)
    if args.config_help:
        return _print_config(config, "rb.pipeline.default_config()")
    if args.report_only:
        print(f"wrote {evaluation.report_folder(Path(args.out))}")
        return 0
    spec = eval_settings.EvalSpec(
        out=Path(args.out),
        grippers=tuple(grippers.gripper(g) for g in args.gripper),  # an unknown name: the registry's error
        methods=() if args.direct_only else tuple(m for m in args.methods.split(",") if m),
        tasks=eval_tasks.parse_task_seeds(args.tasks),
        seeds=tuple(range(args.seed, args.seed + args.repeats)) if args.repeats >= 1 else (),
        pile_dir=Path(args.piles) if args.piles else None,
        layout=args.layout,
        config=config,
        workers=args.workers or os.cpu_count() or 1,
        executor=_executor(args),
        videos=args.videos,
    )
    summary = evaluation.evaluate(spec, report=not args.no_report)
    print(json.dumps(summary, indent=1))
    return 0


def _dataset(args: argparse.Namespace) -> int:
    from rbcore import dataset

    verified = {"verified": dataset.verify(args.path)} if args.verify else {}
    print(json.dumps(dataset.stats(args.path) | verified, indent=1))
    return 0


def _train(args: argparse.Namespace, overrides: list[str]) -> int:
    from learn import train

    config = apply_overrides(load_config(args.config or shipped_config("pickable")), overrides)
    if args.config_help:
        return _print_config(config, args.config or "configs/pickable.py")
    result = train.train_and_evaluate(config, Path(args.workdir), log=_log)
    print(
        json.dumps(
            {
                "workdir": args.workdir,
                "start_step": result.start_step,
                "step": result.step,
                "best_step": result.best_step,
                "best_value": result.best_value,
            },
            indent=1,
        )
    )
    return 0


def _export(args: argparse.Namespace) -> int:
    from learn import export

    step_dir = export.export(Path(args.checkpoint), Path(args.out))
    print(f"exported {step_dir} -> {args.out}")
    return 0


def _pipeline_options(sp: argparse.ArgumentParser) -> None:
    sp.add_argument(
        "--method",
        default="reorientbot",
        help="reorientation method of rb.reorient_methods (default reorientbot): heuristic, heuristic_screen, "
        "reorientbot or one of its ablations; an unknown name lists them all",
    )
    sp.add_argument(
        "--scorers",
        default=None,
        metavar="DIR",
        help="reorientbot: folder with pickable_<gripper>/ and reorientable_<gripper>/ (default: assets/scorers)",
    )
    sp.add_argument(
        "--seed", type=int, action=bounded(0), default=0, help="seed of grasp sampling, IK restarts and the planner"
    )
    sp.add_argument("--json", default=None, help="also write the task result as JSON to this file")
    sp.add_argument(
        "--no-video",
        action="store_true",
        help="write no video of the executed task (default: OUT/video.mp4 from the overview camera in real time, "
        "a GIF without imageio-ffmpeg; OUT/trajectory.npz, the recorded states, is written with or without it)",
    )


DEMO_TASK = "1003:right"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``rb`` (``--config.*`` overrides are split off before parsing)."""
    from rb.video import EVAL_VIDEOS
    from sim.grippers import DEFAULT_GRIPPER, GRIPPERS

    gripper_help = "suction gripper: " + "; ".join(f"{g.name}, {g.description}" for g in GRIPPERS.values())
    gripper_help += f" (default {DEFAULT_GRIPPER})"

    p = Parser(prog="rb", description="reorientbot: learned reorientation for specific-posed placement")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    cli_assets.add_parser(sub)

    gen = sub.add_parser("generate", help="generate data")
    gsub = gen.add_subparsers(dest="sub", required=True, metavar="WHAT")
    gp = gsub.add_parser(
        "piles",
        help="settled piles: train and evaluation splits with disjoint seeds",
        description="Overrides: --config.FIELD=VALUE (fields of configs/piles.py).",
    )
    gp.add_argument(
        "--n", type=int, action=bounded(1), default=1200, help="piles in all (default 1200: 1000 train + 200 eval)"
    )
    gp.add_argument("--out", default="data/piles", help="output folder (default data/piles)")
    gp.add_argument("--config", default=None, help="pile config file (default: the shipped configs/piles.py)")
    gp.add_argument("--workers", type=int, action=bounded(1), default=None, help="processes (default: all cores)")
    gp.add_argument(
        "--eval-fraction",
        type=float,
        action=bounded(0, 1, below=True),
        default=1 / 6,
        help="share of evaluation piles (default 1/6)",
    )
    add_config_help(gp)
    gp.set_defaults(func=_generate_piles, takes_overrides=True)
    for kind, what in (
        ("pickable", "released reorientation candidates, settled and labelled by goal-grasp reachability"),
        ("reorientable", "(grasp, candidate) pairs labelled graspable / placable / reorientable + trajectory length"),
    ):
        gl = gsub.add_parser(
            kind,
            help=f"{kind} dataset: {what}",
            description=f"Overrides: --config.FIELD=VALUE (fields of configs/{kind}_data.py). Resumable: rerun the "
            "same command after an interruption.",
        )
        gl.add_argument(
            "--config", default=None, help=f"data config file (default: the shipped configs/{kind}_data.py)"
        )
        gl.add_argument("--out", required=True, help="dataset folder (new, or this run's to resume it)")
        gl.add_argument("--workers", type=int, action=bounded(1), default=None, help="processes (default: all cores)")
        add_executor_options(gl)
        add_config_help(gl)
        gl.set_defaults(func=_generate_labels, takes_overrides=True)

    for name, helptext in (
        ("demo", "build the default task, print a summary and write pictures"),
        ("show", "render a task's scene, heightmap and target depth/mask to PNG"),
    ):
        sp = sub.add_parser(name, help=helptext)
        # The demo's task needs a reorientation that the heuristic baseline manages (see README).
        default_task = DEMO_TASK if name == "demo" else "1000:front"
        sp.add_argument("--task", default=default_task, help=f"SEED:FACE[:INDEX] (default {default_task})")
        sp.add_argument("--gripper", default=DEFAULT_GRIPPER, choices=sorted(GRIPPERS), help=gripper_help)
        sp.add_argument("--piles", default=None, help="pile folder from `rb generate piles` (default: simulate)")
        sp.add_argument("--out", default=f"out/{name}", help=f"output folder (default out/{name})")
        if name == "show":
            from sim.render import VIEWS

            sp.add_argument(
                "--views",
                nargs="+",
                default=list(VIEWS),
                choices=list(VIEWS),
                metavar="VIEW",
                help=f"camera views of the scene to render, of {', '.join(VIEWS)} (default: all); the heightmap, "
                "depth and mask images are always written",
            )
        else:
            _pipeline_options(sp)
            sp.add_argument("--no-pipeline", action="store_true", help="only the summary and pictures of the task")
        sp.set_defaults(func=_demo if name == "demo" else _show)

    rp = sub.add_parser("run", help="run the pick-(reorient-)place pipeline on one task and print the result table")
    rp.add_argument("--task", default="1000:front", help="SEED:FACE[:INDEX] (default 1000:front)")
    rp.add_argument("--gripper", default=DEFAULT_GRIPPER, choices=sorted(GRIPPERS), help=gripper_help)
    rp.add_argument("--piles", default=None, help="pile folder from `rb generate piles` (default: simulate)")
    rp.add_argument(
        "--out",
        default="out/run",
        help="folder for pictures of the key states, the video and trajectory.npz (default out/run)",
    )
    rp.add_argument(
        "--no-pictures", action="store_true", help="write nothing to --out: no pictures, no video, no trajectory.npz"
    )
    _pipeline_options(rp)
    rp.set_defaults(func=_run)

    vp = sub.add_parser(
        "view",
        help="serve a 3-D view of a task in the browser (viser): the world, goal and, with --result, a run's "
        "candidates by score, chosen pose and trajectory under a time slider",
        description="Needs the viser package (the project's `viewer` extra). Serves until Ctrl-C.",
    )
    vp.add_argument("--task", default="1000:front", help="SEED:FACE[:INDEX] (default 1000:front)")
    vp.add_argument("--gripper", default=DEFAULT_GRIPPER, choices=sorted(GRIPPERS), help=gripper_help)
    vp.add_argument("--piles", default=None, help="pile folder from `rb generate piles` (default: simulate)")
    vp.add_argument(
        "--result",
        default=None,
        metavar="DIR",
        help="an `rb run --out DIR` folder of this task: its trajectory.npz and selection.npz (default: the task's "
        "initial state)",
    )
    vp.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1; 0.0.0.0: every one)")
    vp.add_argument(
        "--port", type=int, action=bounded(0, 65535), default=8080, help="port (default 8080; in use: the next free)"
    )
    vp.set_defaults(func=_view)

    evp = sub.add_parser(
        "eval",
        help="the paper's evaluation: task set, direct filter, methods on the kept tasks, tables, plots, report",
        description="Overrides: --config.FIELD=VALUE (rb.pipeline.default_config fields, e.g. "
        "--config.scene=heightmap). Resumable: rerun the same command after an interruption.",
    )
    evp.add_argument("--gripper", nargs="+", default=[DEFAULT_GRIPPER], help=" and/or ".join(sorted(GRIPPERS)))
    evp.add_argument("--methods", default="heuristic", help="comma-separated reorientation methods")
    evp.add_argument(
        "--tasks",
        default="0:200",
        help="task seeds: A:B, A, or a comma-separated list of them, e.g. 3,17,40:45 (default 0:200; 3 faces each)",
    )
    evp.add_argument("--seed", type=int, action=bounded(0), default=0, help="first run seed (default 0)")
    evp.add_argument(
        "--repeats", type=int, action=bounded(0), default=1, help="run seeds per method: seed .. seed+repeats-1"
    )
    evp.add_argument("--workers", type=int, action=bounded(1), default=None, help="processes (default: all cores)")
    evp.add_argument("--piles", default=None, help="pile folder from `rb generate piles` (default: simulate into OUT)")
    evp.add_argument("--layout", default="original", help="shelf layout: original (default) or compact")
    evp.add_argument("--out", required=True, help="output folder (new, or this run's to resume it)")
    evp.add_argument("--direct-only", action="store_true", help="only the direct filter (no method runs)")
    evp.add_argument("--no-report", action="store_true", help="skip the tables, plots and report at the end")
    evp.add_argument(
        "--videos",
        default="none",
        choices=EVAL_VIDEOS,
        help="none (default), or failed: a video of each failed unit this run executes a motion of, rendered in its "
        "worker, in OUT/videos/<gripper>_<method>_<task>_seed<k>.mp4 (the records are the same either way)",
    )
    evp.add_argument(
        "--report-only", action="store_true", help="only write the report of every record already in --out (no runs)"
    )
    add_executor_options(evp)
    add_config_help(evp)
    evp.set_defaults(func=_eval, takes_overrides=True)

    dp = sub.add_parser(
        "dataset", help="summarise a labelled dataset: samples and positive rates per split and class, size on disk"
    )
    dp.add_argument("path", help="a dataset folder from `rb generate pickable|reorientable`")
    dp.add_argument(
        "--verify",
        action="store_true",
        help="first check every file against the checksums in the manifest (without it, only their sizes); a "
        "damaged file is an error that lists them all",
    )
    dp.set_defaults(func=_dataset, needs_mujoco=False)

    tp = sub.add_parser(
        "train",
        help="train a scorer (pickable or reorientable) on a labelled dataset; resumes a killed run",
        description="Overrides: --config.FIELD=VALUE (learn.train.default_config fields, e.g. --config.batch_size=8).",
    )
    tp.add_argument(
        "--config",
        default=None,
        help="training config (default: the shipped configs/pickable.py; configs/reorientable.py for the other model)",
    )
    tp.add_argument("--workdir", required=True, help="output folder: checkpoints, metrics.jsonl, curves.png")
    add_config_help(tp)
    tp.set_defaults(func=_train, takes_overrides=True, needs_mujoco=False)

    ep = sub.add_parser("export", help="export a checkpoint to a scorer folder loadable without orbax or training code")
    ep.add_argument("checkpoint", help="a workdir (its best checkpoint), its checkpoints/ folder or a step folder")
    ep.add_argument("--out", required=True, help="output folder (scorer.json + weights.msgpack)")
    ep.set_defaults(func=_export, needs_mujoco=False)

    from rb.bench import listing

    bench = sub.add_parser(
        "bench",
        help="benchmarks (results go to docs/BENCHMARKS.md)",
        usage="rb bench NAME [options] [--config.FIELD=VALUE ...] | rb bench --list",
        description="Runs one benchmark and prints its result as JSON; `rb bench NAME --help` lists its options.",
        epilog=listing(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    bench.add_argument("what", nargs="?", metavar="NAME", help="the benchmark")
    bench.add_argument("--list", action="store_true", help="list the benchmarks and analysis scripts")
    bench.add_argument("options", nargs=argparse.REMAINDER, help="the benchmark's options")
    bench.set_defaults(func=_bench, takes_overrides=True)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rb`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        rest, overrides = split_overrides(argv)
        args = build_parser().parse_args(rest)
        if getattr(args, "needs_mujoco", True) and not getattr(args, "list", False):
            from sim import gl_backend_problem

            problem = gl_backend_problem()
            if problem:
                raise RenderError(problem)
        if getattr(args, "takes_overrides", False):
            return args.func(args, overrides)
        if overrides:
            raise RbError(f"`rb {args.command}` takes no --config overrides")
        return args.func(args)
    except RbError as e:
        print(f"rb: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rb: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
