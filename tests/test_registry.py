"""The backend registries (:mod:`traceforge.registry`) load their package once, whoever asks first."""

from __future__ import annotations

import sys
import threading

import pytest

from traceforge.registry import Registry, UnknownBackend


def test_two_threads_asking_first_both_find_the_backend(tmp_path, monkeypatch):
    """A package whose backend module takes a while to import (a heavy import, a slow disk): two
    threads ask for it at once. Before the registry's lock the second found a registry marked
    loaded and empty: "unknown thing backend 'slow'; known: "."""
    pkg = tmp_path / "racepkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from traceforge.registry import Registry\nREG = Registry('thing', 'racepkg')\n")
    (pkg / "slow.py").write_text(
        "import time\ntime.sleep(0.3)\nfrom racepkg import REG\n\n\n@REG.register('slow')\nclass Slow:\n"
        "    def __init__(self, x):\n        self.x = x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "racepkg", raising=False)
    monkeypatch.delitem(sys.modules, "racepkg.slow", raising=False)
    import racepkg

    reg: Registry = racepkg.REG
    got, errors = [], []

    def ask(i: int) -> None:
        try:
            got.append(reg.create("slow", i).x)
        except Exception as e:  # noqa: BLE001 (the test reports what each thread met)
            errors.append(repr(e))

    threads = [threading.Thread(target=ask, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and sorted(got) == [0, 1], errors
    with pytest.raises(UnknownBackend, match="known: slow"):
        reg.get("missing")
