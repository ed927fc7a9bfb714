"""`import traceforge` stays light: heavy packages load only with the backend that needs them."""

import subprocess
import sys


def test_core_import_pulls_no_heavy_modules():
    code = ("import sys, traceforge, traceforge.pipeline, traceforge.batch, traceforge.cli, traceforge.registry;"
            "traceforge.registry.CAMERAS.entries(); traceforge.registry.TRACKERS.entries();"
            "print(' '.join(m for m in ('torch', 'pycolmap', 'open3d', 'fastapi') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"import traceforge pulled in: {out}"


def test_the_library_never_imports_the_service_or_workers():
    """traceforge -> service -> workers -> traceforge was a cycle: the library finds the service's commands
    through an entry point and only loads them when the command line is built."""
    code = ("import sys, traceforge, traceforge.pipeline, traceforge.batch, traceforge.cli, traceforge.export.cli;"
            "print(' '.join(m for m in sys.modules if m.split('.')[0] in ('service', 'workers')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"the library imported: {out}"
    help_text = subprocess.run([sys.executable, "-m", "traceforge.cli", "--help"], capture_output=True, text=True,
                               check=True).stdout
    assert "serve" in help_text and "worker" in help_text  # still one command line


def test_the_job_model_does_not_import_its_stores():
    code = "import sys, workers.jobs; print(' '.join(m for m in sys.modules if m.startswith('workers.')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "workers.jobs", out
