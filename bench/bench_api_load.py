"""API load benchmark: N concurrent uploads of a small clip from one client process (httpx async).

Every job is then polled with ``GET /v1/jobs/{id}`` until it ends; the report gives upload and
GET latencies (p50/p99, the GETs measured while the workers are busy), the status codes seen, and
how many jobs succeeded. Against a running server::

    python bench/bench_api_load.py --url http://127.0.0.1:8000 --token TOKEN --clip clip.mp4 --n 50

or let it start its own ``serve`` (temporary data folder, synthetic 160x120 clip)::

    python bench/bench_api_load.py --start --workers 2 --n 50
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
TERMINAL = ("succeeded", "failed", "canceled")


def percentile(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))]


async def run_load(base_url: str, token: str, clip: Path, n: int, poll_s: float = 1.0,
                   timeout_s: float = 900, options: dict | None = None) -> dict:
    """Upload ``clip`` ``n`` times concurrently, poll each job to its end; returns the report."""
    data = clip.read_bytes()
    codes: Counter[int] = Counter()
    up_lat: list[float] = []
    get_lat: list[float] = []
    limits = httpx.Limits(max_connections=n + 8, max_keepalive_connections=n + 8)
    form = {"options": json.dumps(options)} if options else {}
    async with httpx.AsyncClient(base_url=base_url, headers={"Authorization": f"Bearer {token}"}, timeout=120,
                                 limits=limits) as c:

        async def one(i: int) -> dict | None:
            t = time.perf_counter()
            r = await c.post("/v1/jobs", files={"file": (f"clip{i:03d}{clip.suffix}", data)}, data=form)
            up_lat.append(time.perf_counter() - t)
            codes[r.status_code] += 1
            if r.status_code != 202:
                return None
            jid = r.json()["id"]
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                await asyncio.sleep(poll_s * random.uniform(0.5, 1.5))  # clients are not in lock-step
                t = time.perf_counter()
                g = await c.get(f"/v1/jobs/{jid}")
                get_lat.append(time.perf_counter() - t)
                codes[g.status_code] += 1
                if g.status_code == 200 and g.json()["status"] in TERMINAL:
                    return g.json()
            return None

        t0 = time.perf_counter()
        jobs = await asyncio.gather(*(one(i) for i in range(n)))
        wall = time.perf_counter() - t0
    ms = lambda x: round(1000 * x, 1)  # noqa: E731
    return {
        "n": n, "wall_s": round(wall, 2),
        "succeeded": sum(1 for j in jobs if j and j["status"] == "succeeded"),
        "failed": [j["error"] for j in jobs if j and j["status"] != "succeeded"],
        "unfinished": sum(1 for j in jobs if j is None),
        "status_codes": dict(sorted(codes.items())), "n_5xx": sum(v for k, v in codes.items() if k >= 500),
        "upload_ms": {"p50": ms(percentile(up_lat, 50)), "p99": ms(percentile(up_lat, 99))},
        "get_job_ms": {"p50": ms(percentile(get_lat, 50)), "p99": ms(percentile(get_lat, 99)), "n": len(get_lat)},
    }


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _make_clip(folder: Path) -> Path:
    sys.path.insert(0, str(REPO))
    from traceforge.synthetic.render import SceneSpec, render
    from traceforge.synthetic.writers import write_video

    seq = render(SceneSpec(width=160, height=120, n_frames=32, camera="orbit", seed=5))
    return write_video(folder / "clip.mp4", seq.rgb, seq.fps)


def _start_server(folder: Path, workers: int, token: str) -> tuple[subprocess.Popen, str]:
    cfg = folder / "fast.json"
    cfg.write_text(json.dumps({"chunk": {"method": "fixed", "window": 16}}))
    port = _free_port()
    env = dict(os.environ, TRACEFORGE_API_TOKENS=f"bench:{token}", PYTHONPATH=str(REPO), GLOG_minloglevel="2")
    proc = subprocess.Popen([sys.executable, "-m", "traceforge.service.cli", "serve", "--data", str(folder / "data"), "--port",
                             str(port), "--workers", str(workers), "--config", str(cfg), "--poll-s", "0.2",
                             "--no-access-log"], cwd=REPO, env=env, stdout=open(folder / "serve.log", "wb"),
                            stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    for _ in range(300):
        try:
            if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise SystemExit(f"server did not start; see {folder / 'serve.log'}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", help="a running server (else --start)")
    p.add_argument("--token", help="API token for --url")
    p.add_argument("--start", action="store_true", help="start a server with a temporary data folder")
    p.add_argument("--workers", type=int, default=2, help="worker processes of the started server")
    p.add_argument("--clip", type=Path, help="video to upload (default: a synthetic 160x120, 32-frame clip)")
    p.add_argument("--n", type=int, default=50, help="concurrent uploads")
    p.add_argument("--poll-s", type=float, default=1.0,
                   help="mean GET interval per job (1 s: a polling client; much faster and the one Python client "
                        "process, not the server, becomes the bottleneck)")
    args = p.parse_args(argv)
    if not args.start and not (args.url and args.token):
        p.error("give --url and --token, or --start")
    with tempfile.TemporaryDirectory(prefix="tf-bench-") as tmp:
        folder = Path(tmp)
        clip = args.clip or _make_clip(folder)
        proc = None
        url, token = args.url, args.token
        if args.start:
            token = secrets.token_urlsafe(16)
            proc, url = _start_server(folder, args.workers, token)
        try:
            report = asyncio.run(run_load(url, token, clip, args.n, args.poll_s))
        finally:
            if proc is not None:
                proc.send_signal(signal.SIGTERM)
                proc.wait(30)
    print(json.dumps(report, indent=2))
    return 0 if report["n_5xx"] == 0 and report["succeeded"] == args.n else 1


if __name__ == "__main__":
    sys.exit(main())
