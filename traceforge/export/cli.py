"""``traceforge export foxglove|tracegen|lerobot``: hook with ``add_commands(subparsers)``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .filters import add_filter_args, filters_from_args


def cmd_foxglove(args: argparse.Namespace) -> int:
    from .foxglove import export_foxglove

    folder = Path(args.folder)
    if not (folder / "manifest.json").exists():
        print(f"traceforge export foxglove: {folder} is not an output folder (no manifest.json)", file=sys.stderr)
        return 2
    try:
        counts = export_foxglove(folder, args.output, point_stride=args.point_stride,
                                 filters=filters_from_args(args))
    except ValueError as e:
        print(f"traceforge export foxglove: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"output": str(args.output), "messages": counts}))
    return 0


def cmd_tracegen(args: argparse.Namespace) -> int:
    from .tracegen import export_tracegen

    out = Path(args.out)
    if not out.is_dir():
        print(f"traceforge export tracegen: {out} is not a folder", file=sys.stderr)
        return 2
    try:
        summary = export_tracegen(out, args.output, include_2d=args.include_2d, gaps=args.gaps,
                                  depth_png=args.depth_png, filters=filters_from_args(args))
    except ValueError as e:
        print(f"traceforge export tracegen: {e}", file=sys.stderr)
        return 2
    n = sum(len(v["samples"]) for v in summary.values())
    eps = sum(1 for v in summary.values() if v["samples"])
    print(json.dumps({"output": str(args.output), "episodes": eps, "samples": n,
                      "skipped": {k: v["skipped"] for k, v in summary.items() if v["skipped"]}}))
    return 0


def cmd_lerobot(args: argparse.Namespace) -> int:
    from .lerobot import export_lerobot

    if not Path(args.out).is_dir():
        print(f"traceforge export lerobot: {args.out} is not a folder", file=sys.stderr)
        return 2
    try:
        res = export_lerobot(args.out, args.output, repo_id=args.repo_id, instruction_style=args.instruction_style,
                             filters=filters_from_args(args))
    except ValueError as e:
        print(f"traceforge export lerobot: {e}", file=sys.stderr)
        return 2
    print(json.dumps(res))
    return 0


def cmd_rerun(args: argparse.Namespace) -> int:
    from .rerun import export_rerun

    folder = Path(args.folder)
    if not (folder / "manifest.json").exists():
        print(f"traceforge export rerun: {folder} is not an output folder (no manifest.json)", file=sys.stderr)
        return 2
    try:
        counts = export_rerun(folder, args.output, filters=filters_from_args(args))
    except ValueError as e:
        print(f"traceforge export rerun: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"output": str(args.output), **counts}))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from .report import write_report

    if not Path(args.out).is_dir():
        print(f"traceforge report: {args.out} is not a folder", file=sys.stderr)
        return 2
    try:
        res = write_report(args.out, args.output, filters=filters_from_args(args))
    except ValueError as e:
        print(f"traceforge report: {e}", file=sys.stderr)
        return 2
    print(json.dumps(res))
    return 0


def add_commands(subparsers) -> argparse.ArgumentParser:
    """Add ``export`` (foxglove, tracegen, lerobot, rerun) and ``report`` to a ``add_subparsers()`` object."""
    e = subparsers.add_parser("export", help="export outputs to other tools (Foxglove MCAP, TraceGen, LeRobot, Rerun)")
    sub = e.add_subparsers(dest="export_command", required=True)
    f = sub.add_parser("foxglove", help="one OUT/<video_id> folder -> an MCAP file for Foxglove")
    f.add_argument("folder", type=Path, help="OUT/<video_id>")
    f.add_argument("-o", "--output", type=Path, required=True, help="the .mcap file to write")
    f.add_argument("--point-stride", type=int, default=2, help="depth pixels: keep every N-th in u and v")
    add_filter_args(f)
    f.set_defaults(func=cmd_foxglove)
    t = sub.add_parser("tracegen", help="OUT -> TraceGen episode folders (one episode per video)")
    t.add_argument("out", type=Path, help="the OUT folder of `traceforge process`")
    t.add_argument("-o", "--output", type=Path, required=True, help="dataset folder to write")
    t.add_argument("--include-2d", action="store_true", help="also write 2D chunks (2-channel traj)")
    t.add_argument("--gaps", choices=["hold", "neginf"], default="hold",
                   help="invalid steps before a point's last valid step: hold the previous value or -inf")
    t.add_argument("--depth-png", action="store_true", help="also write depth/<key>.png (x10000, clipped)")
    add_filter_args(t)
    t.set_defaults(func=cmd_tracegen)
    lr = sub.add_parser("lerobot", help="OUT -> a LeRobotDataset (v3.0): one episode per chunk, a frame per triplet")
    lr.add_argument("out", type=Path, help="the OUT folder of `traceforge process`")
    lr.add_argument("-o", "--output", type=Path, required=True, help="dataset folder to write (replaced)")
    lr.add_argument("--repo-id", default="traceforge/export", help="the dataset's name (LeRobotDataset(repo_id, root=DIR))")
    lr.add_argument("--instruction-style", default="imperative",
                    help="the instruction used as each episode's task (imperative, human, natural, stepwise)")
    add_filter_args(lr)
    lr.set_defaults(func=cmd_lerobot)
    r = sub.add_parser("rerun", help="one OUT/<video_id> folder -> a Rerun recording (.rrd)")
    r.add_argument("folder", type=Path, help="OUT/<video_id>")
    r.add_argument("-o", "--output", type=Path, required=True, help="the .rrd file to write")
    add_filter_args(r)
    r.set_defaults(func=cmd_rerun)
    rep = subparsers.add_parser("report", help="OUT -> one self-contained HTML page (+ JSON) on the dataset's quality")
    rep.add_argument("out", type=Path, help="the OUT folder of `traceforge process`")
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
