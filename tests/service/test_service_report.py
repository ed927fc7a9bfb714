"""``GET /v1/jobs/{id}/report`` on the real ``serve``, and the report pages in headless Chromium: they load
with no console error and every figure decodes (nonzero natural size)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import httpx
import pytest
from svc_helpers import REPO
from test_service_web import browser  # noqa: F401  (the headless Chromium fixture)

pytest.importorskip("matplotlib", reason="the report extra (matplotlib) is not installed")
ARTIFACTS = REPO / "artifacts" / "report"


def test_report_route(server, alice, bob, done_job):
    r = alice.get(f"/v1/jobs/{done_job['id']}/report")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert f"job {done_job['id']}" in r.text and "2 chunks" in r.text
    m = alice.get(f"/v1/jobs/{done_job['id']}/manifest").json()
    key = m["triplets"][0]["key"]
    link = f"/v1/jobs/{done_job['id']}/triplets/{key}/trace.npy"
    assert f'href="{link}"' in r.text and alice.get(link).status_code == 200  # the gallery's links work
    assert bob.get(f"/v1/jobs/{done_job['id']}/report").status_code == 404  # another owner's job
    assert httpx.get(f"{server.url}/v1/jobs/{done_job['id']}/report").status_code == 401
    assert "/v1/jobs/{job_id}/report" in httpx.get(server.url + "/openapi.json").json()["paths"]


def _check_page(drv, page: Path, shot: str) -> int:
    drv.get(page.resolve().as_uri())
    sizes = drv.execute_script("return Array.from(document.images).map(i => [i.complete, i.naturalWidth, "
                               "i.naturalHeight, i.alt])")
    errors = [e for e in drv.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    drv.save_screenshot(str(ARTIFACTS / shot))
    assert not errors, json.dumps(errors, indent=1)
    assert sizes and all(c and w > 0 and h > 0 for c, w, h, _ in sizes), sizes
    return len(sizes)


def test_report_pages_in_chromium(browser, alice, done_job, tmp_path):  # noqa: F811
    from exporttools import write_known_out

    from traceforge.export.report import write_report

    write_known_out(tmp_path / "out")
    res = write_report(tmp_path / "out", tmp_path / "report.html")
    assert _check_page(browser, Path(res["html"]), "cli_report.png") == 8 + 6  # 8 figures, 6 gallery cards
    page = tmp_path / "job_report.html"  # the service's page needs a bearer token: fetched, then opened
    page.write_text(alice.get(f"/v1/jobs/{done_job['id']}/report").text)
    assert _check_page(browser, page, "job_report.png") >= 9
    shutil.rmtree(tmp_path / "out")
