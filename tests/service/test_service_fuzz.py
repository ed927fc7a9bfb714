"""Fuzz every route of the OpenAPI document with schemathesis against a real ``serve`` on loopback:
no request may get a 5xx, and every answer must conform to the document (its status listed for the
route, its content type and body schema and headers as documented).

Bounded: a fixed number of examples per route and generation mode (derandomized, no shrinking, no
example database), a per-request timeout and a time budget after which nothing more is sent. The
session refuses to send anywhere but the test server's loopback address and port.
"""

from __future__ import annotations

import time
from collections import Counter
from urllib.parse import urlsplit

import httpx
import pytest
import requests
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis.checks import not_a_server_error
from schemathesis.generation import GenerationMode
from schemathesis.specs.openapi.checks import (content_type_conformance, response_headers_conformance,
                                               response_schema_conformance, status_code_conformance)
from svc_helpers import TOKENS, server_on_store, upload, wait_job

# 12 of each made 374 requests a store in 30 s of a CI run that must stay under 20 minutes.
EXAMPLES = {GenerationMode.POSITIVE: 8, GenerationMode.NEGATIVE: 8}
EXAMPLES_WITH_JOB = 8  # more per route, with the id of a real succeeded job in the path
BUDGET_S = 150.0
REQUEST_TIMEOUT_S = 10.0
# Changing a real job would end the runs that use its id; those routes get random ids only.
MUTATING = {"DELETE", "POST"}
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance,
          response_headers_conformance]


class LoopbackSession(requests.Session):
    """A requests session that refuses every target but one loopback host and port (redirects too)."""

    def __init__(self, port: int):
        super().__init__()
        self.trust_env = False  # no proxies from the environment
        self.port = port

    def send(self, request, **kw):  # type: ignore[override]
        u = urlsplit(request.url)
        if u.scheme != "http" or u.hostname != "127.0.0.1" or u.port != self.port:
            raise AssertionError(f"the fuzz test may only call the test server, not {request.url}")
        return super().send(request, **kw)


@pytest.fixture(scope="module", params=["sqlite", "postgres"])
def fuzz_server(request, tmp_path_factory, clips):
    """A server with one worker, on SQLite or on a fresh PostgreSQL schema (skipped if unreachable)."""
    with server_on_store(request.param, tmp_path_factory.mktemp(f"fuzz-{request.param}") / "data", clips["cfg"],
                         workers=1) as (srv, _):
        yield srv


@pytest.mark.timeout(BUDGET_S + 120)
def test_no_route_gives_a_server_error(fuzz_server, clips):
    with fuzz_server.client("alice") as c:
        job = wait_job(c, upload(c, clips["clip"]).json()["id"])
    assert job["status"] == "succeeded", job
    with fuzz_server.client("alice", limits=httpx.Limits(max_keepalive_connections=0)) as c:
        # Ids no job can have (NUL, too long, a newline) are 404 on either store, never a database error.
        for bad in ("%00", "a%00b", "x" * 65, "abc%0A"):
            for r in (c.get(f"/v1/jobs/{bad}"), c.get(f"/v1/jobs/{bad}/archive"), c.post(f"/v1/jobs/{bad}:cancel"),
                      c.delete(f"/v1/jobs/{bad}")):
                assert r.status_code == 404 and "no job" in r.text, (bad, r.status_code, r.text)
    schema = schemathesis.openapi.from_url(fuzz_server.url + "/openapi.json", timeout=10)
    auth = {"Authorization": f"Bearer {TOKENS['alice']}"}
    session = LoopbackSession(fuzz_server.port)
    t0 = time.monotonic()
    stats: Counter = Counter()
    statuses: Counter = Counter()
    errors: list[str] = []
    operations = [r.ok() for r in schema.get_all_operations()]
    assert len(operations) >= 12, [op.label for op in operations]

    def run(op, strategy, n: int) -> None:
        @settings(max_examples=n, deadline=None, database=None, derandomize=True,
                  phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
        @given(case=strategy)
        def check(case) -> None:
            if time.monotonic() - t0 > BUDGET_S:
                stats["skipped (over budget)"] += 1
                return
            r = case.call(base_url=fuzz_server.url, session=session, headers=auth, timeout=REQUEST_TIMEOUT_S,
                          allow_redirects=False)
            stats["examples"] += 1
            statuses[r.status_code] += 1
            try:
                case.validate_response(r, checks=CHECKS, headers=auth)
            except (AssertionError, BaseExceptionGroup) as e:  # schemathesis: a group of the checks that failed
                errors.append(f"{r.status_code} {op.label}: {case.as_curl_command(headers=auth)}\n  -> {r.text[:300]}"
                              f"\n  {str(e).strip()[:600]}")

        try:
            check()
        except Unsatisfiable:  # e.g. no negative case exists for a route without parameters
            stats["operation/mode pairs with no case"] += 1

    routes = set()
    for op in operations:
        routes.add(op.label)
        for mode, n in EXAMPLES.items():
            run(op, op.as_strategy(generation_mode=mode), n)
        if "{job_id}" in op.path and op.method.upper() not in MUTATING:
            run(op, op.as_strategy(path_parameters={"job_id": job["id"]}), EXAMPLES_WITH_JOB)
    took = time.monotonic() - t0
    summary = (f"schemathesis: {stats['examples']} requests over {len(routes)} operations in {took:.1f} s, "
               f"{len(errors)} failures (5xx or not as documented), {stats['skipped (over budget)']} skipped over budget, "
               f"{stats['operation/mode pairs with no case']} operation/mode pairs with no case; "
               f"statuses {dict(sorted(statuses.items()))}")
    print(summary)
    assert not errors, summary + "\n" + "\n".join(errors[:20])
    assert stats["examples"] >= 200, summary
    assert fuzz_server.proc.poll() is None, "serve died"
