"""``process --engine ray``: one Ray task per input, on an existing cluster (``--address``) or a local one.

Each task runs exactly what ``--jobs N`` runs in a process of its pool (the batch's ``one(item,
video_id, events)``: :func:`traceforge.batch.run_one`, or :func:`traceforge.remote.run_item` for
object storage), so outputs, manifests, resumability and failure isolation are the same: an input's
failure is its failed manifest, never a failed task. A task whose worker process or node dies is
run again by Ray (``max_retries``); outputs are published atomically (a folder renamed, or a manifest
uploaded last), so a retried input is written once and nothing half-written reads as done.

Progress events go through a Ray queue (an actor with ``put``, as the pool's manager queue has) and
are relayed to the driver's callback, which draws the progress bars and, at the end, the summary.

Ray is imported only here, and only when this engine is asked for.
"""

from __future__ import annotations

import logging
from typing import Callable

log = logging.getLogger(__name__)
MAX_RETRIES = 3  # a task lost with its worker or node is retried this many times


def run_ray(todo: list, one: Callable, address: str | None, on_event: Callable[[dict], None] | None,
            num_cpus: float = 1.0) -> list:
    """Run ``one(item, video_id=..., events=...)`` for every ``(item, video_id)`` of ``todo`` as Ray tasks."""
    from .deps import MissingDependency

    if not todo:  # everything done already: no cluster to reach
        return []
    try:
        import ray
        from ray.util.queue import Empty, Queue
    except ImportError:
        raise MissingDependency("--engine ray needs Ray: pip install 'traceforge[ray]'") from None
    started = not ray.is_initialized()
    if started:
        # log_to_driver off: the workers' log lines would interleave with the progress bars
        ray.init(address=address, log_to_driver=False, include_dashboard=False, logging_level=logging.WARNING)
    try:
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        # The queue lives on the driver's node: a worker node that dies must not take the progress with it.
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        q = Queue(actor_options={"num_cpus": 0, "scheduling_strategy": here})
        task = ray.remote(num_cpus=num_cpus, max_retries=MAX_RETRIES)(_task)
        events = _Events(q)
        pending = {task.remote(one, item, vid, events): (item, vid) for item, vid in todo}
        results = []
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=0.2)
            _drain(q, Empty, on_event)
            for ref in done:
                item, vid = pending.pop(ref)
                try:
                    results.append(ray.get(ref))
                except ray.exceptions.RayError as e:  # retries spent (its node kept dying): this input only
                    results.append(_lost(item, vid, e))
        _drain(q, Empty, on_event)
        return results
    finally:
        if started:
            ray.shutdown()


def _lost(item, video_id: str, e: BaseException):
    from .result import InputResult

    log.error("%s: its Ray task failed: %s", item, e)
    return InputResult(str(getattr(item, "source", item)), video_id, "failed",
                       reason=f"the Ray task failed after {MAX_RETRIES} retries ({type(e).__name__}); run again to retry")


class _Events:
    """The queue as a task sees it: a progress event that cannot be sent is dropped, never an input's failure."""

    def __init__(self, q):
        self.q = q

    def put(self, ev: dict) -> None:
        try:
            self.q.put(ev, timeout=10)
        except Exception as e:  # noqa: BLE001 - progress only
            log.debug("progress event dropped: %s", e)


def _task(one: Callable, item, video_id: str, events):
    return one(item, video_id=video_id, events=events)


def _drain(q, empty, on_event) -> None:
    while True:
        try:
            ev = q.get_nowait()
        except empty:
            return
        if on_event:
            on_event(ev)
