"""``traceforge export foxglove|tracegen|lerobot|rerun`` and ``traceforge report``: hook with ``add_commands(subparsers)``."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

from ..fs import is_url
from .filters import add_filter_args, filters_from_args


def cmd_foxglove(args: argparse.Namespace) -> int:
    from .foxglove import export_foxglove

    return _run("traceforge export foxglove", args, "folder", lambda: {"output": str(args.output), "messages":
                export_foxglove(args.folder, args.output, point_stride=args.point_stride,
                                filters=filters_from_args(args))}, output_folder=True)


def cmd_tracegen(args: argparse.Namespace) -> int:
    from .tracegen import export_tracegen

    def call() -> dict:
        summary = export_tracegen(args.out, args.output, include_2d=args.include_2d, gaps=args.gaps,
                                  depth_png=args.depth_png, filters=filters_from_args(args))
        return {"output": str(args.output), "episodes": sum(1 for v in summary.values() if v["samples"]),
                "samples": sum(len(v["samples"]) for v in summary.values()),
                "skipped": {k: v["skipped"] for k, v in summary.items() if v["skipped"]}}

    return _run("traceforge export tracegen", args, "out", call)


def _run(cmd: str, args: argparse.Namespace, attr: str, call, output_folder: bool = False) -> int:
    """Check the input ``args.<attr>`` (a folder, or with ``output_folder`` one ``OUT/<video_id>``), run
    ``call()``, print its result as JSON; a bad input or a ValueError is one line on stderr and exit
    status 2. A URL (``s3://bucket/out/``) is read from a copy of its done folders, made for the call
    (the report's, whose page links to the files, is kept beside the page as ``<page>.data/``)."""
    if is_url(getattr(args, attr)):
        from ..fs import StorageError, mirror_done

        keep = Path(f"{args.output}.data") if attr == "out" and cmd.endswith("report") else None
        scratch = keep or Path(tempfile.mkdtemp(prefix="traceforge-export-"))
        try:
            setattr(args, attr, mirror_done(getattr(args, attr), scratch))
            return _run(cmd, args, attr, call, output_folder)
        except StorageError as e:
            print(f"{cmd}: {e}", file=sys.stderr)
            return 2
        finally:
            if keep is None:
                shutil.rmtree(scratch, ignore_errors=True)
    path = Path(getattr(args, attr))
    if output_folder and not (path / "manifest.json").exists():
        why = f"{path} is not an output folder (no manifest.json)"
    elif not path.is_dir():
        why = f"{path} is not a folder"
    else:
        try:
            res = call()
        except ValueError as e:
            why = str(e)
        else:
            print(json.dumps(res))
            return 0
    print(f"{cmd}: {why}", file=sys.stderr)
    return 2


def cmd_lerobot(args: argparse.Namespace) -> int:
    from .lerobot import export_lerobot

    return _run("traceforge export lerobot", args, "out", lambda: export_lerobot(
        args.out, args.output, repo_id=args.repo_id, instruction_style=args.instruction_style,
        filters=filters_from_args(args)))


def cmd_rerun(args: argparse.Namespace) -> int:
    from .rerun import export_rerun

    return _run("traceforge export rerun", args, "folder", lambda: {
        "output": str(args.output), **export_rerun(args.folder, args.output, filters=filters_from_args(args))},
        output_folder=True)


def cmd_report(args: argparse.Namespace) -> int:
    from .report import write_report

    if is_url(args.out) and args.output is None:
        args.output = Path("report.html")  # not beside a bucket: here
    return _run("traceforge report", args, "out", lambda: write_report(args.out, args.output,
                                                                    filters=filters_from_args(args)))


def add_commands(subparsers) -> argparse.ArgumentParser:
    """Add ``export`` (foxglove, tracegen, lerobot, rerun) and ``report`` to a ``add_subparsers()`` object."""
    e = subparsers.add_parser("export", help="export outputs to other tools (Foxglove MCAP, TraceGen, LeRobot, Rerun)")
    sub = e.add_subparsers(dest="export_command", required=True)
    f = sub.add_parser("foxglove", help="one OUT/<video_id> folder -> an MCAP file for Foxglove")
    f.add_argument("folder", help="OUT/<video_id> (or its URL)")
    f.add_argument("-o", "--output", type=Path, required=True, help="the .mcap file to write")
    f.add_argument("--point-stride", type=int, default=2, help="depth pixels: keep every N-th in u and v")
    add_filter_args(f)
    f.set_defaults(func=cmd_foxglove)
    t = sub.add_parser("tracegen", help="OUT -> TraceGen episode folders (one episode per video)")
    t.add_argument("out", help="the OUT folder of `traceforge process` (or its URL: s3://bucket/out/)")
    t.add_argument("-o", "--output", type=Path, required=True, help="dataset folder to write")
    t.add_argument("--include-2d", action="store_true", help="also write 2D chunks (2-channel traj)")
    t.add_argument("--gaps", choices=["hold", "neginf"], default="hold",
                   help="invalid steps before a point's last valid step: hold the previous value or -inf")
    t.add_argument("--depth-png", action="store_true", help="also write depth/<key>.png (x10000, clipped)")
    add_filter_args(t)
    t.set_defaults(func=cmd_tracegen)
    lr = sub.add_parser("lerobot", help="OUT -> a LeRobotDataset (v3.0): one episode per chunk, a frame per triplet")
    lr.add_argument("out", help="the OUT folder of `traceforge process` (or its URL: s3://bucket/out/)")
    lr.add_argument("-o", "--output", type=Path, required=True, help="dataset folder to write (replaced)")
    lr.add_argument("--repo-id", default="traceforge/export", help="the dataset's name (LeRobotDataset(repo_id, root=DIR))")
    lr.add_argument("--instruction-style", default="imperative",
                    help="the instruction used as each episode's task (imperative, human, natural, stepwise)")
    add_filter_args(lr)
    lr.set_defaults(func=cmd_lerobot)
    r = sub.add_parser("rerun", help="one OUT/<video_id> folder -> a Rerun recording (.rrd)")
    r.add_argument("folder", help="OUT/<video_id> (or its URL)")
    r.add_argument("-o", "--output", type=Path, required=True, help="the .rrd file to write")
    add_filter_args(r)
    r.set_defaults(func=cmd_rerun)
    rep = subparsers.add_parser("report", help="OUT -> one self-contained HTML page (+ JSON) on the dataset's quality")
    rep.add_argument("out", help="the OUT folder of `traceforge process` (or its URL: s3://bucket/out/)")
    rep.add_argument("-o", "--output", type=Path, default=None, help="the HTML file (default OUT/report.html); "
                     "the figures' numbers go beside it as <name>.json")
    add_filter_args(rep)
    rep.set_defaults(func=cmd_report)
    return e


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="traceforge")
    add_commands(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
