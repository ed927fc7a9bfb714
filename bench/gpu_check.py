"""One prepared check of the learned backends on a GPU machine.

Reports, for each learned backend (VGGT camera, CoTracker3 tracking), the time per chunk of 32,
64 and 128 frames and the peak GPU memory, through the TraceForge adapters (preprocessing, windows,
mapping back included). Weights come from TRACEFORGE_VGGT_WEIGHTS / TRACEFORGE_COTRACKER_WEIGHTS;
where those are absent the networks get RANDOM weights (timing and memory are the same, results are
meaningless) and the output says so. Nothing is downloaded.

    python bench/gpu_check.py                       # GPU: 32/64/128 frames at 640x480
    python bench/gpu_check.py --cpu-smoke           # CPU: a tiny run that checks the wiring

Needs torch and the upstream packages (``vggt``, ``cotracker``); a backend whose package is absent is
reported and skipped, and the script exits 0.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def frames_for(n: int, width: int, height: int) -> np.ndarray:
    """``n`` frames of the synthetic scene (rendered small once, cycled forth and back, resized)."""
    import cv2

    from traceforge.synthetic.render import SceneSpec, render

    base = render(SceneSpec(width=160, height=120, n_frames=16, camera="orbit", seed=1)).rgb
    cyc = np.concatenate([base, base[::-1]])
    idx = np.arange(n) % len(cyc)
    return np.stack([cv2.resize(cyc[i], (width, height), interpolation=cv2.INTER_LINEAR) for i in idx])


def build_vggt(device: str):
    import torch

    from traceforge.learned import load_state

    from vggt.models.vggt import VGGT

    w = os.environ.get("TRACEFORGE_VGGT_WEIGHTS")
    model = VGGT()
    if w and os.path.isfile(w):
        model.load_state_dict(load_state(Path(w)))
        note = f"real weights {w}"
    else:
        torch.manual_seed(0)
        note = "RANDOM weights (TRACEFORGE_VGGT_WEIGHTS unset or missing): timings only, outputs meaningless"
    return model.eval().to(device), note


def build_cotracker(device: str):
    from cotracker.predictor import CoTrackerPredictor

    w = os.environ.get("TRACEFORGE_COTRACKER_WEIGHTS")
    if w and os.path.isfile(w):
        if "online" in Path(w).name:
            from cotracker.predictor import CoTrackerOnlinePredictor

            return CoTrackerOnlinePredictor(checkpoint=w).eval().to(device), f"real weights {w} (online)"
        return CoTrackerPredictor(checkpoint=w).eval().to(device), f"real weights {w}"
    note = "RANDOM weights (TRACEFORGE_COTRACKER_WEIGHTS unset or missing): timings only, outputs meaningless"
    return CoTrackerPredictor(checkpoint=None).eval().to(device), note


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[32, 64, 128])
    ap.add_argument("--size", default="640x480", help="video WxH")
    ap.add_argument("--window", type=int, default=None, help="VGGT window (default TRACEFORGE_WINDOW or 48)")
    ap.add_argument("--overlap", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--backends", nargs="+", default=["vggt", "cotracker3"])
    ap.add_argument("--cpu-smoke", action="store_true", help="tiny CPU run: 4 frames at 96x64")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    a = ap.parse_args(argv)

    from traceforge.deps import available

    if not available("torch"):
        print("torch is not installed: pip install 'traceforge[learned]' (or torch); nothing to check")
        return 0
    import torch

    from traceforge import geometry as geo
    from traceforge.camera.vggt import VGGTBackend
    from traceforge.config import Config
    from traceforge.learned import LearnedConfig
    from traceforge.tracking.cotracker import CoTrackerBackend
    from traceforge.types import Chunk, Clip, Tracks

    if a.cpu_smoke:
        device, sizes, (W, H) = "cpu", [4], (96, 64)
    else:
        if not torch.cuda.is_available():
            print("no CUDA GPU here: run with --cpu-smoke for the CPU wiring check")
            return 0
        device, sizes = "cuda", a.frames
        W, H = map(int, a.size.lower().split("x"))
    lc = LearnedConfig.from_env()
    lc.device = device
    if a.window:
        lc.window = a.window
    if a.overlap:
        lc.overlap = a.overlap
    if a.cpu_smoke:
        lc.window, lc.overlap = 3, 1  # exercise the window join too
    gpu = torch.cuda.get_device_name(0) if device == "cuda" else "cpu"
    print(f"device: {gpu}; torch {torch.__version__}; video {W}x{H}; VGGT window {lc.window} overlap {lc.overlap}")
    cfg = Config()
    results = []
    for name in a.backends:
        pkg = {"vggt": "vggt", "cotracker3": "cotracker"}[name]
        if not available(pkg):
            print(f"{name}: upstream package '{pkg}' is not installed (install it from its GitHub repository); skipped")
            continue
        model, note = (build_vggt if name == "vggt" else build_cotracker)(device)
        print(f"{name}: {note}")
        if name == "vggt":
            be = VGGTBackend(cfg, model=model, learned=lc)
        else:
            be = CoTrackerBackend(cfg, model=model, learned=lc)
        for i, n in enumerate([sizes[0]] + list(sizes)):  # run 0 warms up (kernels, allocator): not reported
            frames = frames_for(n, W, H)
            clip = Clip(chunk=Chunk(0, 0, n), frames=frames, depth=None, indices=np.arange(n), fps=30.0)
            q = geo.grid_points(W, H, cfg.track.grid)
            row = {"backend": name, "frames": n, "size": [W, H], "weights": "real" if note.startswith("real") else "random"}
            try:
                times = []
                for _ in range(a.repeat):
                    if device == "cuda":
                        torch.cuda.synchronize()
                        torch.cuda.reset_peak_memory_stats()
                    t0 = time.perf_counter()
                    if name == "vggt":
                        be.estimate(clip, Tracks(uv=np.repeat(q[None], n, 0), vis=np.ones((n, len(q)), bool)), None)
                    else:
                        be.track(clip, q)
                    if device == "cuda":
                        torch.cuda.synchronize()
                    times.append(time.perf_counter() - t0)
                row["seconds"] = float(min(times))
                row["ms_per_frame"] = 1000 * row["seconds"] / n
                if device == "cuda":
                    row["peak_gpu_gib"] = torch.cuda.max_memory_allocated() / 2**30
            except torch.cuda.OutOfMemoryError as e:  # noqa: PERF203
                row["error"] = f"out of GPU memory: {str(e).splitlines()[0]}"
                torch.cuda.empty_cache()
            if i == 0:
                continue
            results.append(row)
            print(json.dumps(row))
        del be, model
        if device == "cuda":
            torch.cuda.empty_cache()
    if a.json:
        a.json.write_text(json.dumps(results, indent=1))
    if not results:
        print("no learned backend could run (upstream packages absent); exit 0")
    return 0


if __name__ == "__main__":
    sys.exit(main())
