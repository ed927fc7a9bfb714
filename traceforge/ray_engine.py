"""``process --engine ray``: one Ray task per input, on an existing cluster (``--address``) or a local one.

Each task runs exactly what ``--jobs N`` runs in a process of its pool (the batch's ``one(item,
video_id, events)``: :func:`traceforge.batch.run_one`, or :func:`traceforge.remote.run_item` for
object storage), so outputs, manifests, resumability and failure isolation are the same: an input's
failure is its failed manifest, never a failed task. A task whose worker process or node dies is
run again by Ray (``max_retries``); outputs are published atomically (a folder renamed, or a manifest
uploaded last), so a retried input is written once and nothing half-written reads as done.

Progress events go to a small actor on the driver's node (:class:`_Progress`), which the driver empties
every 0.2 s into its callback (the progress bars; at the end, the summary). A task sends its events
without waiting for them (no ``ray.get`` in a task): a task blocked in ``ray.get`` lends its CPU back
to Ray, which then starts one more worker process on that node, and a batch of small inputs ran up
to twice as slow (cold workers, more tasks than CPUs).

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
    except ImportError:
        raise MissingDependency("--engine ray needs Ray: pip install 'traceforge[ray]'") from None
    started = not ray.is_initialized()
    if started:
        # log_to_driver off: the workers' log lines would interleave with the progress bars
        ray.init(address=address, log_to_driver=False, include_dashboard=False, logging_level=logging.WARNING)
    try:
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        # The mailbox lives on the driver's node: a worker node that dies must not take the progress with it.
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        progress = ray.remote(num_cpus=0, scheduling_strategy=here)(_Progress).remote()
        task = ray.remote(num_cpus=num_cpus, max_retries=MAX_RETRIES)(_task)
        events = _Events(progress)
        pending = {task.remote(one, item, vid, events): (item, vid) for item, vid in todo}
        results = []
        while pending:
            done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0.2)
            _drain(ray, progress, on_event)
            for ref in done:
                item, vid = pending.pop(ref)
                try:
                    results.append(ray.get(ref))
                except ray.exceptions.RayError as e:  # retries spent (its node kept dying): this input only
                    results.append(_lost(item, vid, e))
        _drain(ray, progress, on_event)
        return results
    finally:
        if started:
            ray.shutdown()


def _lost(item, video_id: str, e: BaseException):
    from .result import InputResult

    log.error("%s: its Ray task failed: %s", item, e)
    return InputResult(str(getattr(item, "source", item)), video_id, "failed",
                       reason=f"the Ray task failed after {MAX_RETRIES} retries ({type(e).__name__}); run again to retry")


class _Progress:
    """The driver's mailbox for progress events (a Ray actor on the driver's node)."""

    def __init__(self):
        self.events: list[dict] = []

    def put(self, ev: dict) -> None:
        self.events.append(ev)

    def take(self) -> list[dict]:
        out, self.events = self.events, []
        return out


class _Events:
    """The mailbox as a task sees it: ``put`` sends and does not wait (see the module's note); an event
    that cannot be sent is dropped, never an input's failure."""

    def __init__(self, actor):
        self.actor = actor

    def put(self, ev: dict) -> None:
        try:
            self.actor.put.remote(ev)
        except Exception as e:  # noqa: BLE001 - progress only
            log.debug("progress event dropped: %s", e)


def _task(one: Callable, item, video_id: str, events):
    return one(item, video_id=video_id, events=events)


def _drain(ray, progress, on_event) -> None:
    try:
        evs = ray.get(progress.take.remote(), timeout=10)
    except Exception as e:  # noqa: BLE001 - progress only: the results still come back with the tasks
        log.debug("progress not read: %s", e)
        return
    for ev in evs:
        if on_event:
            on_event(ev)
