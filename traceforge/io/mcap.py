"""ROS 2 MCAP recordings (CDR messages, decoded with ``mcap_ros2``).

Topics are found by schema: colour = ``sensor_msgs/msg/Image`` (rgb8 bgr8 rgba8 bgra8 mono8) or
``CompressedImage`` (jpeg/png); depth = ``Image`` 16UC1 (mm) / 32FC1 (m), or a 16UC1 PNG
``CompressedImage``; intrinsics from ``sensor_msgs/msg/CameraInfo`` (``k``, ``d``) on the topic
sharing the colour topic's namespace. Ranking rules are in :mod:`traceforge.io.mcap_topics`;
``color_topic``/``depth_topic`` override them. The chosen topics are in ``info.extra``.

Streaming: messages are read in log-time order (file order when the file has no index, e.g. a
recording that was cut off) and each colour frame is paired with the depth message nearest in
header-stamp time within half a frame period, holding only a few messages in memory. An unpaired
colour frame gets ``depth=None``; ``info.has_depth`` says whether the recording has depth at all.
A file that breaks midway is read up to the break (``info.extra['decode_error']``), as videos are.
No undistortion happens here; :func:`traceforge.io.open_source` handles CameraInfo distortion.
"""

from __future__ import annotations

import logging
import struct
from collections import deque
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from traceforge.io import mcap_topics as mt
from traceforge.io.base import BaseSource, fps_from_stamps
from traceforge.io.errors import InputError
from traceforge.io.readers import Reader, register
from traceforge.types import Frame, SourceInfo

log = logging.getLogger(__name__)

SCAN_LIMIT = 3000  # messages looked at when opening, to find topics and the frame rate
FPS_SAMPLES = 60  # colour stamps used for the fps estimate
MAX_PENDING = 16  # colour frames held while waiting for their depth


def detect(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() == ".mcap"


class _Broken(Exception):
    """The MCAP library failed while reading: the file is damaged from this point on."""


def _raw_stamp(data: bytes) -> int | None:
    """Header stamp straight from CDR bytes (Image, CompressedImage and CameraInfo all start with
    std_msgs/Header), so the fps can be estimated without decoding whole images."""
    if len(data) < 12:
        return None
    fmt = "<iI" if data[1] & 1 else ">iI"  # encapsulation kind: odd = little endian
    sec, nsec = struct.unpack_from(fmt, data, 4)
    return sec * 10**9 + nsec if (sec or nsec) else None


def _messages(path: Path, indexed: bool, topics: Iterable[str] | None) -> Iterator[tuple]:
    """(schema, channel, message, decoder factory) in log-time order; library errors -> _Broken.

    Messages are decoded by the caller (:func:`_decode`) only where needed: opening a file looks
    at thousands of messages but decodes one per topic.
    """
    from mcap.reader import NonSeekingReader, SeekingReader
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    with open(path, "rb") as f:
        try:
            r = (SeekingReader if indexed else NonSeekingReader)(f)
            # no log-time sort without an index: NonSeekingReader would load everything to sort
            it = r.iter_messages(topics=list(topics) if topics else None, log_time_order=indexed)
        except Exception as e:
            raise _Broken(_why(e)) from e
        while True:
            try:
                schema, channel, msg = next(it)
            except StopIteration:
                return
            except Exception as e:  # the library raises many kinds on damaged data
                raise _Broken(_why(e)) from e
            yield schema, channel, msg, factory


def _why(e: Exception) -> str:
    from mcap.exceptions import EndOfFile

    if isinstance(e, EndOfFile):
        return "the file ends in the middle of a record (truncated?)"
    return f"{type(e).__name__}: {e}"


def _decode(schema: Any, channel: Any, msg: Any, factory: Any) -> Any:
    dec = factory.decoder_for(channel.message_encoding, schema)
    if dec is None:
        raise _Broken(f"cannot decode topic {channel.topic}")
    try:
        return dec(msg.data)
    except Exception as e:
        raise _Broken(f"message on {channel.topic} does not decode: {e}") from e


def _probe(path: Path) -> tuple[bool, dict[str, str], dict[str, int], dict[str, Any], dict]:
    """-> (indexed, {topic: schema name}, {topic: message count}, {topic: first decoded
    message} for image/camera-info topics, {topic: [stamps, int ns]} for image topics)."""
    from mcap.exceptions import McapError
    from mcap.reader import SeekingReader

    with open(path, "rb") as f:
        try:
            r = SeekingReader(f)
        except (McapError, struct.error) as e:  # struct.error: shorter than the magic
            raise InputError(path, "not an MCAP file (no MCAP magic at the start)") from e
        try:
            summary = r.get_summary()
        except Exception as e:  # cut-off file: no footer / summary
            log.info("%s: no readable summary (%s); scanning from the start", path, e)
            summary = None
    indexed = bool(summary and summary.chunk_indexes)
    schemas: dict[str, str] = {}
    counts: dict[str, int] = {}
    if summary:
        stats = summary.statistics.channel_message_counts if summary.statistics else {}
        for ch in summary.channels.values():
            sch = summary.schemas.get(ch.schema_id)
            schemas[ch.topic] = sch.name if sch else "?"
            if ch.id in stats:
                counts[ch.topic] = stats[ch.id]
    kinds = (mt.IMAGE, mt.COMPRESSED, mt.CAMERA_INFO)
    wanted = [t for t, s in schemas.items() if mt.short_type(s) in kinds] if indexed else None
    first: dict[str, Any] = {}
    stamps: dict[str, list[int]] = {}
    if indexed and not wanted:
        return indexed, schemas, counts, first, stamps
    try:
        for i, (schema, ch, msg, fac) in enumerate(_messages(path, indexed, wanted)):
            name = schema.name if schema else "?"
            schemas.setdefault(ch.topic, name)
            kind = mt.short_type(name)
            if kind not in kinds:
                continue
            if ch.topic not in first:
                first[ch.topic] = _decode(schema, ch, msg, fac)
            if kind != mt.CAMERA_INFO and len(stamps.setdefault(ch.topic, [])) < FPS_SAMPLES:
                stamps[ch.topic].append(_raw_stamp(msg.data) or msg.log_time)
            done = all(len(v) >= FPS_SAMPLES for v in stamps.values())
            if i >= SCAN_LIMIT or (indexed and done and len(first) == len(wanted or ())):
                break
    except _Broken as e:
        if not first:
            raise InputError(path, f"damaged MCAP file ({e})") from e
        log.warning("%s: stopped scanning at a damaged part (%s)", path, e)
    return indexed, schemas, counts, first, stamps


def pair_nearest(events: Iterable[tuple[str, float, Any]], tol: float,
                 max_pending: int = MAX_PENDING) -> Iterator[tuple[float, Any, Any]]:
    """Pair each colour event with the nearest-in-time depth event within ``tol`` seconds.

    ``events``: ``("color" | "depth", stamp, payload)`` in arrival order, each kind with
    non-decreasing stamps. Yields ``(stamp, color_payload, depth_payload or None)`` in colour
    order. A colour frame is released once a depth newer than ``stamp + tol`` arrived (no better
    match can follow) or when more than ``max_pending`` colour frames wait, which bounds memory
    when depth stalls.
    """
    pending: deque = deque()
    depths: deque = deque()
    last = -np.inf

    def best(ts: float) -> Any:
        if not depths:
            return None
        s, p = min(depths, key=lambda d: abs(d[0] - ts))
        return p if abs(s - ts) <= tol else None

    for kind, ts, payload in events:
        (pending if kind == "color" else depths).append((ts, payload))
        newest = depths[-1][0] if depths else -np.inf
        while pending and (newest > pending[0][0] + tol or len(pending) > max_pending):
            last, p = pending.popleft()
            yield last, p, best(last)
        horizon = (pending[0][0] if pending else last) - tol
        while depths and (depths[0][0] < horizon or len(depths) > 4 * max_pending):
            depths.popleft()
    while pending:
        ts, p = pending.popleft()
        yield ts, p, best(ts)


class McapSource(BaseSource):
    def __init__(self, path: Path, color_topic: str | None = None,
                 depth_topic: str | None = None):
        if path.stat().st_size == 0:
            raise InputError(path, "file is empty")
        self._indexed, schemas, counts, first, stamps = _probe(path)
        listing = ", ".join(f"{t} [{s}]" for t, s in sorted(schemas.items())) or "none"
        cls = {t: mt.classify(schemas[t], m) for t, m in first.items()}
        colors = [t for t, c in cls.items() if c == "color"]
        depths = [t for t, c in cls.items() if c == "depth"]
        if not colors and not color_topic:
            what = "no colour image topic found" if depths else "no image topic found"
            raise InputError(path, f"{what} (topics: {listing})")
        ctopic = color_topic or min(colors, key=lambda t: mt.color_rank(t, schemas[t],
                                                                        counts.get(t, 0)))
        if cls.get(ctopic) != "color":
            raise InputError(path, f"colour topic {ctopic} is not a colour image topic "
                                   f"(topics: {listing})")
        size = mt.image_size(first[ctopic])
        if size is None:
            raise InputError(path, f"the first image on {ctopic} does not decode")
        extra: dict[str, Any] = {"color_topic": ctopic, "topics": dict(sorted(schemas.items())),
                                 "indexed": self._indexed}
        if len(colors) > 1:
            extra["color_candidates"] = sorted(colors)
            log.info("%s: %d colour topics; using %s", path, len(colors), ctopic)
        dtopic = self._pick_depth(path, depth_topic, depths, ctopic, size, cls, first, counts,
                                  listing, extra)
        st = stamps.get(ctopic) or [0]
        # int ns until made relative: float seconds near 1.7e9 keep only ~0.2 us
        fps, extra["fps_assumed"] = fps_from_stamps((np.asarray(st) - st[0]) * 1e-9)
        self._t0_ns = int(st[0])
        K = dist = None
        infos = [t for t, s in schemas.items() if mt.short_type(s) == mt.CAMERA_INFO and t in first]
        if infos:
            itopic = min(infos, key=lambda t: mt.info_rank(t, ctopic))
            K, dist, notes = mt.intrinsics(first[itopic], size, rectified="rect" in ctopic.lower())
            extra.update(notes, camera_info_topic=itopic)
        self._color, self._depth = ctopic, dtopic
        self.info = SourceInfo(
            path=path, kind="mcap", fps=fps, width=size[0], height=size[1],
            n_frames=counts.get(ctopic), K=K, dist=dist, has_depth=dtopic is not None,
            depth_source=f"mcap:{dtopic}" if dtopic else None, extra=extra)

    @staticmethod
    def _pick_depth(path, depth_topic, depths, ctopic, size, cls, first, counts, listing, extra):
        if depth_topic:
            if cls.get(depth_topic) != "depth":
                raise InputError(path, f"depth topic {depth_topic} is not a 16UC1/32FC1 depth "
                                       f"image topic (topics: {listing})")
            if mt.image_size(first[depth_topic]) != size:
                raise InputError(path, f"depth topic {depth_topic} is "
                                       f"{mt.image_size(first[depth_topic])}, colour {ctopic} is "
                                       f"{size}: depth must be registered to the colour image")
            extra["depth_topic"] = depth_topic
            return depth_topic
        same = [t for t in depths if mt.image_size(first[t]) == size]
        if len(same) < len(depths):
            extra["depth_skipped"] = sorted(set(depths) - set(same))
            log.warning("%s: ignoring depth topics of another size than %s: %s", path, ctopic,
                        extra["depth_skipped"])
        if not same:
            return None
        dtopic = min(same, key=lambda t: mt.depth_rank(t, ctopic, counts.get(t, 0)))
        extra["depth_topic"] = dtopic
        return dtopic

    def _events(self) -> Iterator[tuple[str, float, Any]]:
        topics = [self._color] + ([self._depth] if self._depth else [])
        for schema, ch, msg, fac in _messages(self.info.path, self._indexed, topics):
            kind = "color" if ch.topic == self._color else "depth"
            m = _decode(schema, ch, msg, fac)
            st = m.header.stamp
            ns = st.sec * 10**9 + st.nanosec if (st.sec or st.nanosec) else msg.log_time
            yield kind, (ns - self._t0_ns) * 1e-9, m

    def _depth_time(self, m) -> float | None:
        """The depth image's own header time on the colour's clock (None when it has no stamp)."""
        st = m.header.stamp
        return (st.sec * 10**9 + st.nanosec - self._t0_ns) * 1e-9 if (st.sec or st.nanosec) else None

    def frames(self) -> Iterator[Frame]:
        info = self.info
        tol = 0.02 if info.extra.get("fps_assumed") else 0.5 / info.fps
        events = self._events()
        pairs = (pair_nearest(events, tol) if self._depth
                 else ((ts, m, None) for _, ts, m in events))
        n = unmatched = bad = 0
        try:
            for ts, cmsg, dmsg in pairs:
                rgb = mt.to_rgb(cmsg)
                if rgb is None or rgb.shape[:2] != (info.height, info.width):
                    bad += 1  # a frame that won't decode, or changed size: skip, keep the stream
                    continue
                depth = mt.to_depth(dmsg) if dmsg is not None else None
                if depth is not None and depth.shape != rgb.shape[:2]:
                    depth = None
                unmatched += int(self._depth is not None and depth is None)
                yield Frame(index=n, time=float(ts), rgb=rgb, depth=depth,
                            depth_time=self._depth_time(dmsg) if depth is not None else None)
                n += 1
        except _Broken as e:
            if n == 0:
                raise InputError(info.path, f"no frame could be read ({e})") from e
            info.extra["decode_error"] = f"reading stopped after {n} frames: {e}"
            log.warning("%s: %s; keeping the %d good frames", info.path,
                        info.extra["decode_error"], n)
        finally:
            info.extra["depth_unmatched"] = int(unmatched)
            if bad:
                info.extra["bad_color_frames"] = bad
                log.warning("%s: skipped %d colour frames that did not decode", info.path, bad)
        if n == 0:
            raise InputError(info.path, f"no frame on {self._color} could be decoded")


def open_mcap(path: Path, color_topic: str | None = None,
              depth_topic: str | None = None) -> McapSource:
    return McapSource(Path(path), color_topic, depth_topic)


register(Reader("mcap", detect, lambda p, color_topic=None, depth_topic=None, **_: open_mcap(p, color_topic, depth_topic),
                order=40, file_exts=frozenset({".mcap"}), what="an .mcap recording"))
