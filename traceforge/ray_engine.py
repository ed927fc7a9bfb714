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

With ``num_gpus`` (``--num-gpus``, for the learned backends) the inputs go instead to a pool of
actors, each holding ``num_gpus`` GPUs and one CPU for the whole batch, as many as the cluster's GPUs
hold (at most one per input): an actor is one long-lived worker process, so a model is loaded once
per actor (:func:`traceforge.learned.cached_model` keeps it for the process), not once per video, as
a GPU task would (Ray's ``max_calls`` is 1 for GPU tasks by default: a fresh worker each call). Each
actor runs one input at a time and gets the next as it finishes one. An actor lost with its process
or node leaves the pool (Ray does not restart it: ``max_restarts=0``) and its input goes to another
actor, at most :data:`MAX_RETRIES` times; when every actor is lost, a new one is asked for while the
cluster still has the GPUs (:func:`_on_pool`).

Ray is imported only here, and only when this engine is asked for.
"""

from __future__ import annotations

import logging
from typing import Callable

log = logging.getLogger(__name__)
MAX_RETRIES = 3  # a task lost with its worker or node is retried this many times


def run_ray(todo: list, one: Callable, address: str | None, on_event: Callable[[dict], None] | None,
            num_cpus: float = 1.0, num_gpus: float = 0.0) -> list:
    """Run ``one(item, video_id=..., events=...)`` for every ``(item, video_id)`` of ``todo`` as Ray tasks
    (``num_gpus`` > 0: on a pool of actors holding that many GPUs each)."""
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
        events = _Events(progress)
        if num_gpus > 0:
            results = _on_pool(ray, todo, one, events, progress, on_event, num_cpus, num_gpus)
        else:
            task = ray.remote(num_cpus=num_cpus, max_retries=MAX_RETRIES)(_task)
            pending = {task.remote(one, item, vid, events): (item, vid) for item, vid in todo}
            results = _collect(ray, pending, progress, on_event)
        _drain(ray, progress, on_event)
        return results
    finally:
        if started:
            ray.shutdown()


def _collect(ray, pending: dict, progress, on_event) -> list:
    """Results of ``pending`` ({ref: (item, video_id)}) as they finish, progress relayed meanwhile."""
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
    return results


def _on_pool(ray, todo: list, one: Callable, events, progress, on_event, num_cpus: float, num_gpus: float) -> list:
    """The inputs on a pool of actors, one input at a time each. An actor lost with its process or node
    leaves the pool and its input goes to another (at most :data:`MAX_RETRIES` times); when none is
    left, a new one is asked for while the cluster still has the GPUs."""
    from .deps import MissingDependency

    def gpus() -> float:
        return float(ray.cluster_resources().get("GPU", 0))

    size = min(len(todo), int(gpus() // num_gpus + 1e-9))
    if size < 1:
        raise MissingDependency(f"--num-gpus {num_gpus:g}: the Ray cluster has {gpus():g} GPUs "
                                "(start its nodes with GPUs, or leave --num-gpus out)")
    cls = ray.remote(num_cpus=num_cpus, num_gpus=num_gpus, max_restarts=0)(_Worker)
    idle = [cls.remote(one) for _ in range(size)]
    log.info("an actor pool of %d, %g GPU(s) each", size, num_gpus)
    queue = [(item, vid, 0) for item, vid in reversed(todo)]  # popped from the end: in order
    pending, results, actors = {}, [], list(idle)
    try:
        while queue or pending:
            while queue and idle:
                actor, (item, vid, tries) = idle.pop(), queue.pop()
                pending[actor.run.remote(item, vid, events)] = (item, vid, tries, actor)
            if not pending:  # every actor lost, inputs left
                if gpus() < num_gpus:
                    why = f"every worker of the pool was lost and the cluster has no {num_gpus:g} GPUs left"
                    results += [_lost(item, vid, RuntimeError(why), why) for item, vid, _ in queue]
                    break
                idle.append(cls.remote(one))
                actors.append(idle[-1])
                continue
            done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0.2)
            _drain(ray, progress, on_event)
            for ref in done:
                item, vid, tries, actor = pending.pop(ref)
                try:
                    results.append(ray.get(ref))
                    idle.append(actor)
                except ray.exceptions.RayActorError as e:  # its process or node died: the input goes again
                    if tries < MAX_RETRIES:
                        queue.append((item, vid, tries + 1))
                    else:
                        results.append(_lost(item, vid, e))
                except ray.exceptions.RayError as e:
                    results.append(_lost(item, vid, e))
                    idle.append(actor)
        return results
    finally:
        for a in actors:  # the pool holds its GPUs until killed
            try:
                ray.kill(a)
            except Exception as e:  # noqa: BLE001 - gone already
                log.debug("actor not killed: %s", e)


class _Worker:
    """One process of the pool: runs ``one`` on input after input (so its models stay loaded)."""

    def __init__(self, one: Callable):
        self.one = one

    def run(self, item, video_id: str, events):
        return self.one(item, video_id=video_id, events=events)


def _lost(item, video_id: str, e: BaseException, why: str | None = None):
    from .result import InputResult

    log.error("%s: its Ray task failed: %s", item, e)
    why = why or f"the Ray task failed after {MAX_RETRIES} retries ({type(e).__name__})"
    return InputResult(str(getattr(item, "source", item)), video_id, "failed", reason=f"{why}; run again to retry")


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
