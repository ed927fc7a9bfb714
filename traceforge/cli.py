"""The ``traceforge`` command line."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from importlib.metadata import entry_points
from pathlib import Path

from .config import load_config, to_dict
from .registry import chunker_names

COMMAND_GROUP = "traceforge.commands"  # entry points: name -> add_commands(subparsers)


def _progress_ui():
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    if not console.is_terminal:  # logs and CI: do not fold the summary into 80 columns
        console = Console(stderr=True, width=160)
    prog = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[info]}"), TimeElapsedColumn(), console=console)
    return console, prog


def cmd_process(args: argparse.Namespace) -> int:
    from rich.markup import escape
    from rich.table import Table

    from .batch import preflight, run_batch

    cfg = load_config(args.config, args.set)
    if args.pose:
        cfg.pose = args.pose
    if args.tracker:
        cfg.tracker = args.tracker
    if args.chunking:
        cfg.chunk.method = args.chunking
    if args.query_stride is not None:
        if args.query_stride < 0:
            raise SystemExit("--query-stride must be 0 (one triplet per chunk) or a positive number of frames")
        cfg.chunk.query_stride = args.query_stride
    if args.color_topic:
        cfg.color_topic = args.color_topic
    if args.depth_topic:
        cfg.depth_topic = args.depth_topic
    if args.previews:
        cfg.output.previews = True
    if args.jobs < 0:
        raise SystemExit("traceforge process: --jobs must be 0 (one a usable CPU, the default) or a number of processes")
    if args.num_gpus and (args.engine != "ray" or args.num_gpus < 0):
        raise SystemExit("traceforge process: --num-gpus needs --engine ray and a positive number (GPUs per worker)")
    shard = None
    if args.shard:
        from .shard import parse_shard

        try:
            shard = parse_shard(args.shard)
        except ValueError as e:
            raise SystemExit(f"traceforge process: {e}") from None
    preflight(cfg)  # a set-up error is one line before any progress display (main() prints it)
    from .fs import is_url

    if any(is_url(u) for u in (args.out, *args.paths)):
        from .remote import check_urls

        check_urls(args.paths, args.out)  # no credentials, no bucket: one line too
    console, prog = _progress_ui()
    state = {"chunks": 0, "triplets": 0, "3d": 0}
    with prog:
        videos = prog.add_task("videos", total=None, info="")
        chunks = prog.add_task("chunks", total=None, info="")

        def on_event(ev: dict) -> None:
            if ev["event"] == "plan":
                prog.update(videos, total=ev["todo"], info=f"{ev['skipped']} already done")
            elif ev["event"] == "chunk":
                state["chunks"] += 1
                state["triplets"] += ev["triplets"]
                state["3d"] += ev["n_3d"]
                prog.update(chunks, completed=state["chunks"],
                            info=f"{ev['video_id']} {ev['frames'][0]}-{ev['frames'][1]} "
                                 f"({state['triplets']} triplets, {state['3d']} 3D)")
            elif ev["event"] == "input":
                r = ev["result"]
                prog.advance(videos)
                prog.update(videos, info=f"{r['video_id']}: {r['status']}")

        results = run_batch(args.paths, args.out, cfg, jobs=args.jobs, overwrite=args.overwrite, on_event=on_event,
                            shard=shard, engine=args.engine, address=args.address, num_gpus=args.num_gpus)
    table = Table(title=f"traceforge process -> {args.out}" + (f" (shard {shard})" if shard else ""))
    for col in ("input", "status", "chunks", "triplets", "3D", "2D", "reason"):
        table.add_column(col, overflow="fold")
    for r in results:
        style = {"done": "green", "skipped": "cyan", "failed": "red"}[r.status]
        reason = (r.reason or "").replace(r.path + ": ", "")
        # Reasons are plain text: '[learned]' in an install hint must not be taken for rich markup.
        table.add_row(escape(Path(r.path).name), f"[{style}]{r.status}[/{style}]", str(r.n_chunks), str(r.n_triplets),
                      str(r.n_3d), str(r.n_2d), escape(reason))
    from rich.console import Console

    out = Console(width=None if sys.stdout.isatty() else 160)
    out.print(table)
    failed = [r for r in results if not r.ok]
    out.print(f"{len(results) - len(failed)} of {len(results)} inputs complete, {len(failed)} failed")
    return 1 if failed or not (results or shard) else 0  # a shard may hold none of the inputs


def cmd_backends(args: argparse.Namespace) -> int:
    from .registry import CAMERAS, CHUNKERS, TRACKERS

    for reg in (CAMERAS, TRACKERS, CHUNKERS):
        print(f"{reg.kind} backends:")
        for e in reg.entries():
            hint = e.install_hint()
            state = "available" if not hint else f"unavailable ({hint})"
            auto = "" if e.auto_priority is None else f" [auto {e.auto_priority}]"
            print(f"  {e.name:12s} {state}{auto}  {e.summary}")
        order = reg.auto_order()
        if order:
            print(f"  auto -> {order[0].name} (the available backend with the lowest auto priority)")
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    print(json.dumps(to_dict(load_config(args.config, args.set)), indent=2))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import make_demo

    paths = make_demo(Path(args.out))
    for p in paths:
        print(p)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="traceforge", description="Demonstration videos -> 3D-trace training data.")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = p.add_subparsers(dest="command", required=True)

    pr = sub.add_parser("process", help="process videos / recordings / directories into triplets")
    # str, not Path: a URL (s3://bucket/videos/) would lose a slash to Path
    pr.add_argument("paths", nargs="+", help="video, image folder, TUM folder, .mcap, or a directory of them; "
                                             "or a URL of one or a prefix (s3://bucket/videos/, with the s3 extra)")
    pr.add_argument("--out", required=True, help="output folder, or a URL prefix (s3://bucket/out/)")
    pr.add_argument("--config", type=Path, help="JSON or TOML config (any subset; see `traceforge config`)")
    pr.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override one config field, e.g. --set chunk.window=32 --set track.fb_max_px=0.5 "
                         "(repeatable; applied over --config; values are JSON when they parse)")
    pr.add_argument("--pose", help="camera backend: auto, sensor, colmap, vggt, or none for 2D only (see `traceforge backends`)")
    pr.add_argument("--tracker", help="tracker: auto, flowlk, lk, cotracker3 (see `traceforge backends`)")
    pr.add_argument("--chunking", choices=chunker_names(),
                    help="chunks without sidecar segments: motion events (default) or fixed windows of chunk.window frames")
    pr.add_argument("--query-stride", type=int, metavar="N",
                    help="a triplet every N frames of each chunk (default 5); 0 = one triplet per chunk")
    pr.add_argument("--jobs", type=int, default=0,
                    help="inputs processed in parallel (processes); 0 (default): one a usable CPU, within "
                         "the available memory (2 GiB a job), 1 with learned backends")
    pr.add_argument("--overwrite", action="store_true", help="redo inputs that are already complete")
    pr.add_argument("--engine", choices=["local", "ray"], default="local",
                    help="local: --jobs processes; ray: one Ray task per input (the ray extra; docs/scale.md)")
    pr.add_argument("--address", help="with --engine ray: the cluster's address (host:port of its head; "
                                      "default: RAY_ADDRESS, else a local Ray)")
    pr.add_argument("--num-gpus", type=float, default=0, metavar="G",
                    help="with --engine ray: G GPUs per worker, on a pool of long-lived workers that load the "
                         "learned models once each (docs/scale.md)")
    pr.add_argument("--shard", metavar="I/N", help="only the I-th (0-based) of N stable shards of the inputs, "
                                                   "by a hash of the video id (job arrays: --shard $SLURM_ARRAY_TASK_ID/N)")
    pr.add_argument("--color-topic", help="MCAP colour topic (default: detected)")
    pr.add_argument("--depth-topic", help="MCAP depth topic (default: detected)")
    pr.add_argument("--previews", action="store_true", help="write per-chunk previews (overlay mp4/GIF, 3D trace PNG)")
    pr.set_defaults(func=cmd_process)

    b = sub.add_parser("backends", help="list camera and tracker backends and what they need")
    b.set_defaults(func=cmd_backends)

    c = sub.add_parser("config", help="print the resolved configuration")
    c.add_argument("--config", type=Path)
    c.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="as for process")
    c.set_defaults(func=cmd_config)

    d = sub.add_parser("demo", help="render a small synthetic RGB-D scene and a video to try the pipeline on")
    d.add_argument("--out", type=Path, default=Path("demo"))
    d.set_defaults(func=cmd_demo)

    # Command groups that live with their code: the exports (library), and any installed front door
    # that registers an ``add_commands(subparsers)`` under the entry-point group below: the service's
    # serve/worker/submit/token. The library never imports the applications built on it.
    from .export.cli import add_commands as add_export

    add_export(sub)
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        ep.load()(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from .errors import SETUP_ERRORS

    try:  # flag defaults read TRACEFORGE_* variables: a bad one is a set-up error too
        parser = build_parser()
    except SETUP_ERRORS as e:
        print(f"traceforge: {e}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except SETUP_ERRORS as e:  # the user's set-up: one line that says what to do, no traceback
        print(f"traceforge {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
