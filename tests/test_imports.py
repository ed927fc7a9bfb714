"""`import traceforge` stays light: heavy packages load only with the backend that needs them."""

import subprocess
import sys

import pytest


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
            "print(' '.join(m for m in sys.modules if m.split('.')[0] in ('service', 'workers') or m.startswith(('traceforge.service', 'traceforge.workers'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"the library imported: {out}"
    help_text = subprocess.run([sys.executable, "-m", "traceforge.cli", "--help"], capture_output=True, text=True,
                               check=True).stdout
    assert "serve" in help_text and "worker" in help_text  # still one command line


def test_the_job_model_does_not_import_its_stores():
    code = "import sys, traceforge.workers.jobs; print(' '.join(m for m in sys.modules if m.startswith('traceforge.workers.')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "traceforge.workers.jobs", out


@pytest.mark.parametrize("modules", ["traceforge.schema, traceforge.workers.layout",
                                     "traceforge.schema_options, traceforge.service.options"])
def test_contract_and_job_options_models_are_light(modules):
    """The contract's models and the job options load without numpy or cv2, so the API may validate
    with them."""
    code = (f"import sys, {modules}; "
            "print(' '.join(m for m in ('numpy', 'cv2', 'torch') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"{modules} pulled in: {out}"


def test_one_video_id_rule():
    from pathlib import Path

    from traceforge.schema import MAX_ID_LEN, sanitize_id
    from traceforge.store import assign_ids

    long = "a b" * 40
    assert sanitize_id(long) == ("a_b" * 40)[:MAX_ID_LEN] and len(sanitize_id(long)) == 64
    ids = assign_ids([Path(f"/x/{long}.mp4"), Path(f"/y/{long}.mp4")])
    assert list(ids.values())[0] == sanitize_id(long) and all(len(v) <= 64 for v in ids.values())


def test_every_package_folder_is_installed():
    """pyproject.toml lists the packages (service/ and workers/ install as traceforge.service and
    traceforge.workers): every folder with an __init__.py is in the list, and nothing else."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    listed = set(re.findall(r'^    "([\w.]+)",$', (root / "pyproject.toml").read_text(), re.M))
    found = {".".join(d.relative_to(root).parts) for d in (root / "traceforge").rglob("*") if (d / "__init__.py").is_file()}
    assert listed == {"traceforge", "traceforge.service", "traceforge.workers"} | found


def _module_imports() -> dict[str, set[str]]:
    """Each installed module's imports of other installed modules, at module level or inside a
    function (a lazy import that closes a cycle is still a cycle: the modules cannot be understood,
    or moved, one without the other)."""
    import ast
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    roots = {"traceforge": repo / "traceforge", "traceforge.service": repo / "service",
             "traceforge.workers": repo / "workers"}
    files = {}
    for pkg, folder in roots.items():
        for f in folder.rglob("*.py"):
            parts = [p for p in f.relative_to(folder).with_suffix("").parts if p != "__init__"]
            files[".".join([pkg, *parts])] = f
    graph: dict[str, set[str]] = {}
    for name, f in files.items():
        deps = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                deps |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".")[: len(name.split(".")) - node.level + (f.name == "__init__.py")]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                subs = {f"{target}.{a.name}" for a in node.names} & files.keys()
                deps |= subs or {target}  # `from . import prompt` needs the submodule, not the package
        graph[name] = {d for d in deps if d in files and d != name}
    return graph


def test_no_module_level_import_cycle():
    """The library, the service and the workers import each other without a cycle (issue 15: config,
    env and learned imported each other, and the readers' discovery imported its own package)."""
    graph = _module_imports()
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(u: str, path: list[str]) -> None:
        state[u] = 1
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                cycles.append(path[path.index(v):] + [v])
            elif v not in state:
                visit(v, path + [v])
        state[u] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert len(graph) > 50 and not cycles, [" -> ".join(c) for c in cycles]
