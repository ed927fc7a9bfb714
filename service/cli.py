"""Service subcommands: ``serve``, ``worker``, ``submit``, ``token``.

``traceforge.cli`` adds them with :func:`add_commands`; ``python -m traceforge.service.cli`` runs them alone.
Heavy imports (uvicorn, FastAPI, the pipeline) happen inside the commands, so listing ``--help``
stays fast and the API process never loads pipeline backends.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path

from traceforge.env import env_value
from traceforge.workers.jobs import DEFAULT_MAX_ATTEMPTS
from traceforge.workers.settings import _env_int, add_worker_arguments, settings_from_args

from .settings import DEFAULT_HEADER_TIMEOUT_S, DEFAULT_LIMIT_CONCURRENCY, DEFAULT_MAX_UPLOAD_MB, DEFAULT_UPLOAD_IDLE_S

log = logging.getLogger(__name__)


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from traceforge.workers.stores import open_store
    from traceforge.workers.supervisor import LocalWorkers

    from .app import create_app
    from .header_timeout import header_timeout_protocol
    from .settings import ServiceSettings

    settings = ServiceSettings.from_env(args.data, args.db, store_url=args.store,
                                        max_upload_bytes=int(args.max_upload_mb * 2**20),
                                        max_attempts=args.max_attempts, upload_idle_s=args.upload_idle_s)
    if args.store:  # one cheap listing: a missing bucket or refused credentials is one line and exit 2
        from traceforge.workers.storage import open_storage

        open_storage(args.data, args.store).check()
    store = open_store(args.data, args.db)  # creates the schema before any worker polls it
    app = create_app(settings, store)
    workers = None
    n, ws = args.workers, settings_from_args(args)
    if n == "auto":
        from traceforge.batch import auto_jobs
        from traceforge.memory import usable_cpus
        from traceforge.workers.settings import base_config

        n, why = auto_jobs(usable_cpus(), base_config(ws))
        log.info("%d local worker%s (%s)", n, "s" if n != 1 else "", why)
    if n > 0:
        workers = LocalWorkers(n, ws, verbose=getattr(args, "verbose", 0)).start()
    class _Server(uvicorn.Server):
        def handle_exit(self, sig: int, frame: object) -> None:
            # A Ctrl-C or a group SIGTERM reaches the workers too: do not restart them while we stop.
            if workers is not None:
                workers.stop_restarting()
            super().handle_exit(sig, frame)  # type: ignore[arg-type]

    # Slow or silent clients are cut off (header deadline) and the number of connections is capped
    # (beyond it uvicorn answers 503), so they cannot exhaust the process's file descriptors.
    config = uvicorn.Config(app, host=args.host, port=args.port, access_log=not args.no_access_log,
                            log_level="info" if getattr(args, "verbose", 0) else "warning",
                            http=header_timeout_protocol(args.header_timeout_s),
                            limit_concurrency=args.limit_concurrency)
    # uvicorn re-raises the signal that stopped it once it is done; with the default SIGTERM action
    # that would kill us before the workers are stopped, so turn it into an exception.
    signal.signal(signal.SIGTERM, _exit_on_signal)
    try:
        _Server(config).run()
    except (KeyboardInterrupt, SystemExit):
        pass
    finally:
        if workers is not None:
            workers.stop()
    return 0


def _exit_on_signal(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def cmd_worker(args: argparse.Namespace) -> int:
    from traceforge.workers.worker import run_worker

    return run_worker(settings_from_args(args))


def cmd_submit(args: argparse.Namespace) -> int:
    from traceforge.workers.stores import open_store

    from .submit import load_partial_config, print_summary, submit_paths, wait_batch

    options: dict = {}
    for key in ("pose", "tracker"):
        if getattr(args, key):
            options[key] = getattr(args, key)
    try:
        cfg = load_partial_config(args.config)
    except (OSError, ValueError) as e:  # ConfigError and JSON errors are ValueErrors
        print(f"traceforge submit: {args.config}: {e}", file=sys.stderr)
        return 2
    if cfg:
        options["config"] = cfg
    store = open_store(args.data, args.db)
    try:
        batch, jobs = submit_paths(store, args.paths, options, args.max_attempts)
        if not jobs:
            print("traceforge submit: no inputs found", file=sys.stderr)
            return 1
        print(f"queued {len(jobs)} job(s) as batch {batch}", file=sys.stderr)
        if args.no_wait:
            for j in jobs:
                print(f"{j.id}\t{j.input_path}")
            return 0
        try:
            final = wait_batch(store, batch, len(jobs))
        except KeyboardInterrupt:
            print(f"stopped watching; the jobs stay queued (batch {batch})", file=sys.stderr)
            return 130
        return print_summary(final, args.data)
    finally:
        store.close()


def cmd_token(args: argparse.Namespace) -> int:
    from traceforge.workers.stores import open_store

    from .auth import create_token
    from .views import iso

    store = open_store(args.data, args.db)
    try:
        if args.action == "create":
            token = create_token(store, args.name)
            print(token)
            print(f"token for owner {args.name!r}: shown once, store it now (only its hash is kept)", file=sys.stderr)
        elif args.action == "list":
            for t in store.list_tokens():
                print(f"{t['owner']}\t{iso(t['created_at'])}")
        else:
            n = store.revoke_tokens(args.name)
            print(f"revoked {n} token(s) of {args.name!r}", file=sys.stderr)
            return 0 if n else 1
    except ValueError as e:
        print(f"traceforge token: {e}", file=sys.stderr)
        return 2
    finally:
        store.close()
    return 0


def _positive_float(raw: str | float) -> float:
    try:
        value = float(raw)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{raw!r} is not a number") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{raw!r} must be a positive number of seconds")
    return value


def _positive_int(raw: str | int) -> int:
    try:
        value = int(raw)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{raw!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{raw!r} must be at least 1")
    return value


def _data_db(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, help="data folder")
    p.add_argument("--db", default=env_value("TRACEFORGE_DB", str),
                   help="job store URL (postgresql://...) [env TRACEFORGE_DB; default: SQLite in DATA]")


def _workers(value: str) -> int | str:
    """``--workers``: "auto" or a number of processes, 0 or more."""
    if value == "auto":
        return value
    try:
        n = int(value)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected auto or a number of worker processes (0: none), got {value!r}")
    return n


def add_commands(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add ``serve``, ``worker``, ``submit`` and ``token`` to a ``traceforge`` subparsers object."""
    s = subparsers.add_parser("serve", help="run the REST API with N local worker processes")
    add_worker_arguments(s)
    s.set_defaults(nice=_env_int("TRACEFORGE_WORKER_NICE", 10))
    s.add_argument("--host", default="127.0.0.1", help="listen address (default %(default)s)")
    s.add_argument("--port", type=int, default=8000, help="listen port (default %(default)s)")
    s.add_argument("--workers", type=_workers, default="auto",
                   help="local worker processes, restarted if they die; 0: none (the API alone); default auto: "
                        "one a usable CPU within the available memory (2 GiB a worker), 1 with learned weights")
    s.add_argument("--max-upload-mb", type=float, default=DEFAULT_MAX_UPLOAD_MB, help="upload size limit, MiB")
    s.add_argument("--upload-idle-s", type=_positive_float,
                   default=str(env_value("TRACEFORGE_UPLOAD_IDLE_S", float, DEFAULT_UPLOAD_IDLE_S)),
                   help="abandon an upload whose body sends nothing for this long, 400 "
                        "[env TRACEFORGE_UPLOAD_IDLE_S; default %(default)s]")
    s.add_argument("--header-timeout-s", type=_positive_float,
                   default=str(env_value("TRACEFORGE_HEADER_TIMEOUT_S", float, DEFAULT_HEADER_TIMEOUT_S)),
                   help="close a connection whose request headers have not all arrived within this time "
                        "[env TRACEFORGE_HEADER_TIMEOUT_S; default %(default)s]")
    s.add_argument("--limit-concurrency", type=_positive_int,
                   default=str(env_value("TRACEFORGE_LIMIT_CONCURRENCY", int, DEFAULT_LIMIT_CONCURRENCY)),
                   help="most connections and requests at once; beyond it requests get 503 (keep it below the "
                        "open-files limit) [env TRACEFORGE_LIMIT_CONCURRENCY; default %(default)s]")
    s.add_argument("--max-attempts", type=int, default=DEFAULT_MAX_ATTEMPTS, help="attempts per job (default 3)")
    s.add_argument("--no-access-log", action="store_true", help="do not log every request")
    s.set_defaults(func=cmd_serve)

    w = subparsers.add_parser("worker", help="run one worker (with --db postgresql://... on any machine)")
    add_worker_arguments(w, standalone=True)
    w.set_defaults(func=cmd_worker)

    sub = subparsers.add_parser("submit", help="queue local inputs as jobs and follow them to the end")
    sub.add_argument("paths", nargs="+", type=Path, help="video, .mcap, image/TUM folder, or a folder of them")
    _data_db(sub)
    sub.add_argument("--no-wait", action="store_true", help="queue and exit (prints job ids)")
    sub.add_argument("--pose", help="camera backend for these jobs")
    sub.add_argument("--tracker", help="tracker for these jobs")
    sub.add_argument("--config", type=Path, help="partial pipeline config for these jobs (JSON or TOML)")
    sub.add_argument("--max-attempts", type=int, default=DEFAULT_MAX_ATTEMPTS, help="attempts per job")
    sub.set_defaults(func=cmd_submit)

    t = subparsers.add_parser("token", help="create, list or revoke API tokens")
    tsub = t.add_subparsers(dest="action", required=True)
    tc = tsub.add_parser("create", help="create a token for an owner and print it once")
    _data_db(tc)
    tc.add_argument("--name", required=True, help="owner name: the token's jobs belong to it")
    tl = tsub.add_parser("list", help="list token owners")
    _data_db(tl)
    tr = tsub.add_parser("revoke", help="revoke every token of an owner")
    _data_db(tr)
    tr.add_argument("--name", required=True)
    t.set_defaults(func=cmd_token)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m traceforge.service.cli", description="TraceForge job service.")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    add_commands(p.add_subparsers(dest="command", required=True))
    return p


def main(argv: list[str] | None = None) -> int:
    from traceforge.errors import SETUP_ERRORS

    try:  # flag defaults read TRACEFORGE_* variables: a bad one is a set-up error too
        args = build_parser().parse_args(argv)
        level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
        logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        return args.func(args)
    except SETUP_ERRORS as e:
        print(f"traceforge: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
