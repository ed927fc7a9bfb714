#!/usr/bin/env bash
# Create .venv at the repo root and install TraceForge with the extras the tests use.
# torch is pinned to the CPU wheel first: a bare `torch` requirement would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
log=$(mktemp)
# The learned backends' tests run on the CPU with stand-ins; pin the CPU wheel before anything asks for torch.
.venv/bin/python -m pip show torch >/dev/null 2>&1 || .venv/bin/python -m pip install -q torch==2.13.0 >"$log" 2>&1 \
  || { grep -v "^WARNING: Location" "$log" >&2; exit 1; }
if ! .venv/bin/python -m pip install -q -e ".[colmap,service,postgres,export,vlm,lerobot,rerun,report,s3,ray,test]" >"$log" 2>&1; then
  grep -v "^WARNING: Location" "$log" >&2; rm -f "$log"; exit 1
fi
rm -f "$log"
.venv/bin/python -c "import traceforge, cv2, av, mcap" || { echo "install failed" >&2; exit 1; }
