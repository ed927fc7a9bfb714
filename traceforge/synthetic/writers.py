"""Write arrays as the inputs ``traceforge process`` reads: videos, image folders, TUM RGB-D
folders and ROS 2 MCAP recordings. Used by tests and demos.

Shapes and units everywhere: ``rgb`` (T, H, W, 3) uint8 RGB, ``depth`` (T, H, W) float32 metres
(0 or non-finite = unknown), ``K`` (3, 3) pinhole intrinsics in pixels, ``fps`` frames per second.
av and mcap are imported inside the functions so importing this module stays cheap.
"""

from __future__ import annotations

import logging
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from ..io.tum import pose_lines

log = logging.getLogger(__name__)

TUM_T0 = 1700000000.0  # first timestamp of written TUM / MCAP data, seconds (arbitrary epoch)
TUM_DEPTH_SCALE = 5000.0


def write_video(path: Path, rgb: np.ndarray, fps: float, crf: int = 12,
                faststart: bool = True) -> Path:
    """H.264 (libx264, yuv420p) mp4 via PyAV. H and W must be even (yuv420p).

    ``faststart`` puts the index (moov atom) first, as web videos do; then a file cut short still
    opens and its first frames decode. Without it the index is at the end and a cut file does not
    open at all. Note yuv420p halves the chroma resolution, so fine colour detail is lossy.
    """
    import av

    rgb = np.asarray(rgb)
    T, H, W, _ = rgb.shape
    if H % 2 or W % 2:
        raise ValueError(f"yuv420p needs even width and height, got {W}x{H}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    opts = {"movflags": "+faststart"} if faststart else {}
    with av.open(str(path), "w", options=opts) as c:
        s = c.add_stream("libx264", rate=Fraction(fps).limit_denominator(100000))
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.options = {"crf": str(crf), "preset": "medium"}
        for f in rgb:
            for pkt in s.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(f), "rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    return path


def _write_png(path: Path, img: np.ndarray) -> None:
    ok, buf = cv2.imencode(path.suffix, img)
    if not ok:
        raise OSError(f"could not encode {path}")
    buf.tofile(str(path))


def write_images(folder: Path, rgb: np.ndarray, prefix: str = "frame_", ext: str = ".png"
                 ) -> list[Path]:
    """One image per frame: ``frame_00000.png``, ``frame_00001.png``, ..."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, f in enumerate(np.asarray(rgb)):
        p = folder / f"{prefix}{i:05d}{ext}"
        _write_png(p, cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        paths.append(p)
    return paths


def depth_to_u16(depth: np.ndarray, per_metre: float) -> np.ndarray:
    """Metres -> uint16 units (rounded); unknown (0, negative, non-finite) -> 0, clipped to 65535."""
    d = np.nan_to_num(np.asarray(depth, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.round(d * per_metre), 0, 65535).astype(np.uint16)


def write_tum(folder: Path, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, fps: float,
              cam_from_world: np.ndarray | None = None, t0: float = TUM_T0) -> Path:
    """TUM RGB-D layout: ``rgb/<t>.png``, ``depth/<t>.png`` (uint16, 5000 per metre), ``rgb.txt``,
    ``depth.txt``, ``calibration.txt`` (``fx fy cx cy``) and, when ``cam_from_world`` (T, 4, 4)
    is given, ``groundtruth.txt`` (``t tx ty tz qx qy qz qw``, camera-to-world = its inverse).
    """
    folder = Path(folder)
    (folder / "rgb").mkdir(parents=True, exist_ok=True)
    (folder / "depth").mkdir(exist_ok=True)
    names = [f"{t0 + i / fps:.6f}" for i in range(len(rgb))]
    head = "# written by traceforge.synthetic.writers\n"
    for n, f, d in zip(names, rgb, depth):
        _write_png(folder / "rgb" / f"{n}.png", cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        _write_png(folder / "depth" / f"{n}.png", depth_to_u16(d, TUM_DEPTH_SCALE))
    (folder / "rgb.txt").write_text(
        head + "# timestamp filename\n" + "".join(f"{n} rgb/{n}.png\n" for n in names))
    (folder / "depth.txt").write_text(
        head + "# timestamp filename\n" + "".join(f"{n} depth/{n}.png\n" for n in names))
    K = np.asarray(K, np.float64)
    (folder / "calibration.txt").write_text(f"{K[0, 0]} {K[1, 1]} {K[0, 2]} {K[1, 2]}\n")
    if cam_from_world is not None:
        (folder / "groundtruth.txt").write_text(head + "# timestamp tx ty tz qx qy qz qw (camera-to-world)\n"
                                                + pose_lines(names, np.linalg.inv(np.asarray(cam_from_world, np.float64))))
    return folder


# ROS 2 message definitions in the concatenated form rosbag2 stores in MCAP schemas: the main
# type first, then each dependency after a '====' line and 'MSG: pkg/Type'.
_SEP = "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_ROI = ("MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\n"
        "uint32 width\nbool do_rectify\n")
MSGDEFS = {
    "sensor_msgs/msg/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + _SEP + _HEADER + _SEP + _TIME),
    "sensor_msgs/msg/CompressedImage": (
        "std_msgs/Header header\nstring format\nuint8[] data\n" + _SEP + _HEADER + _SEP + _TIME),
    "sensor_msgs/msg/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
        "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
        "uint32 binning_y\nRegionOfInterest roi\n" + _SEP + _HEADER + _SEP + _TIME + _SEP + _ROI),
    "std_msgs/msg/String": "string data\n",
}


def _header(ns: int, frame_id: str) -> dict:
    return {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": frame_id}


def _stamp_ns(t0: float, i: int, fps: float, delay: float = 0.0) -> int:
    # integer nanoseconds: float seconds near 1.7e9 carry only ~0.2 us precision
    return int(round(t0 * 1e9)) + int(round((i / fps + delay) * 1e9))


def _image_msg(t: int, frame_id: str, img: np.ndarray, encoding: str) -> dict:
    img = np.ascontiguousarray(img)
    h, w = img.shape[:2]
    return {"header": _header(t, frame_id), "height": h, "width": w, "encoding": encoding,
            "is_bigendian": 0, "step": img.strides[0], "data": img.tobytes()}


def _camera_info_msg(t: int, frame_id: str, K: np.ndarray, w: int, h: int,
                     dist: np.ndarray | None) -> dict:
    K = np.asarray(K, np.float64)
    P = np.hstack([K, np.zeros((3, 1))])
    d = [] if dist is None else [float(x) for x in dist]
    return {"header": _header(t, frame_id), "height": h, "width": w,
            "distortion_model": "plumb_bob", "d": d or [0.0] * 5,
            "k": K.ravel().tolist(), "r": np.eye(3).ravel().tolist(), "p": P.ravel().tolist(),
            "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def write_mcap(path: Path, rgb: np.ndarray, depth: np.ndarray | None, K: np.ndarray | None,
               fps: float, color: str = "raw", depth_encoding: str = "16UC1",
               color_topic: str = "/camera/color/image_raw",
               depth_topic: str = "/camera/depth/image_raw",
               info_topic: str | None = "/camera/color/camera_info",
               extra_topics: bool = False, dist: np.ndarray | None = None,
               depth_delay: float = 0.0, t0: float = TUM_T0,
               chunk_size: int = 1024 * 1024) -> Path:
    """A ROS 2 MCAP recording (CDR, zstd chunks, with summary/index like rosbag2 writes).

    ``color``: "raw" (sensor_msgs/msg/Image rgb8) or "jpeg" (CompressedImage, quality 95).
    ``depth_encoding``: "16UC1" (uint16 millimetres), "32FC1" (float32 metres) or "png"
    (CompressedImage, compressedDepth 16UC1 PNG, millimetres); ``depth=None`` writes no depth
    topic. ``K`` (3, 3) is written as a CameraInfo on ``info_topic`` once per
    frame (skipped if ``K`` or ``info_topic`` is None). Header stamps are ``t0 + i / fps``; depth
    is stamped ``depth_delay`` seconds later and logged after its colour frame. ``extra_topics``
    adds distractors: a mono8 infrared Image topic with its own CameraInfo (other K) and a
    std_msgs/msg/String topic. A small ``chunk_size`` (bytes) gives many chunks, so that a file
    cut short still holds complete ones.
    """
    from mcap_ros2.writer import Writer

    rgb = np.asarray(rgb)
    T, H, W, _ = rgb.shape
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        sch = {name: w.register_msgdef(name, text) for name, text in MSGDEFS.items()}
        for i in range(T):
            t = _stamp_ns(t0, i, fps)
            if color == "raw":
                w.write_message(color_topic, sch["sensor_msgs/msg/Image"],
                                _image_msg(t, "color", rgb[i], "rgb8"), log_time=t)
            elif color == "jpeg":
                ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb[i], cv2.COLOR_RGB2BGR),
                                       [cv2.IMWRITE_JPEG_QUALITY, 95])
                msg = {"header": _header(t, "color"), "format": "jpeg", "data": buf.tobytes()}
                w.write_message(color_topic, sch["sensor_msgs/msg/CompressedImage"], msg,
                                log_time=t)
            else:
                raise ValueError(f"color must be 'raw' or 'jpeg', not {color!r}")
            if depth is not None:
                td = _stamp_ns(t0, i, fps, depth_delay)
                if depth_encoding == "16UC1":
                    img = depth_to_u16(depth[i], 1000.0)
                elif depth_encoding == "32FC1":
                    img = np.asarray(depth[i], np.float32)
                elif depth_encoding == "png":
                    img = None
                else:
                    raise ValueError(f"depth_encoding must be 16UC1, 32FC1 or png, "
                                     f"not {depth_encoding!r}")
                if img is None:  # image_transport's compressedDepth: 12-byte config + PNG
                    ok, buf = cv2.imencode(".png", depth_to_u16(depth[i], 1000.0))
                    msg = {"header": _header(td, "color"), "format": "16UC1; compressedDepth png",
                           "data": bytes(12) + buf.tobytes()}
                    schema = sch["sensor_msgs/msg/CompressedImage"]
                else:
                    msg, schema = _image_msg(td, "color", img, depth_encoding), sch[
                        "sensor_msgs/msg/Image"]
                # logged just after the colour frame, as a driver publishing both would
                w.write_message(depth_topic, schema, msg, log_time=max(t, td) + 1000)
            if K is not None and info_topic:
                w.write_message(info_topic, sch["sensor_msgs/msg/CameraInfo"],
                                _camera_info_msg(t, "color", K, W, H, dist), log_time=t + 2000)
            if extra_topics:
                ir = cv2.cvtColor(rgb[i], cv2.COLOR_RGB2GRAY)
                w.write_message("/camera/infra1/image_rect_raw", sch["sensor_msgs/msg/Image"],
                                _image_msg(t, "infra1", ir, "mono8"), log_time=t + 3000)
                K2 = np.array([[400.0, 0, W / 2], [0, 400.0, H / 2], [0, 0, 1]])
                w.write_message("/camera/infra1/camera_info", sch["sensor_msgs/msg/CameraInfo"],
                                _camera_info_msg(t, "infra1", K2, W, H, None),
                                log_time=t + 4000)
                w.write_message("/status", sch["std_msgs/msg/String"], {"data": f"frame {i}"},
                                log_time=t + 5000)
        w.finish()
    return path


def write_mcap_strings(path: Path, texts: list[str], topic: str = "/chatter",
                       fps: float = 10.0, t0: float = TUM_T0) -> Path:
    """An MCAP with only a std_msgs/msg/String topic: no images (for bad-input tests)."""
    from mcap_ros2.writer import Writer

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        w = Writer(f)
        s = w.register_msgdef("std_msgs/msg/String", MSGDEFS["std_msgs/msg/String"])
        for i, text in enumerate(texts):
            w.write_message(topic, s, {"data": text}, log_time=_stamp_ns(t0, i, fps))
        w.finish()
    return path
