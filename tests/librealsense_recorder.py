"""Record a RealSense .bag with librealsense's OWN recorder (pyrealsense2 2.57.x, the last
version that records ROS1 .bag) from an ``rs.software_device``, for tests/test_bag_librealsense.py;
or a ROS2 .db3 with the pinned pyrealsense2 (2.59 records only .db3), for tests/test_recordings.py.

Run it as a script with pyrealsense2 2.57 first on PYTHONPATH for a .bag (two versions cannot
share one process), or as is for a .db3::

    PYTHONPATH=DIR python tests/librealsense_recorder.py out.bag --frames 5 --color
    python tests/librealsense_recorder.py out.db3 --frames 5

It writes N deterministic depth images (Z16, from --seed) and, with --color, as many RGB8
images, then plays the bag back with the same librealsense (sensor level, depth only, not real
time) to say which depth frames the file holds. It saves the sent images to an .npz next to the
bag (``depth`` (N, H, W) uint16, ``color`` (N, H, W, 3) uint8, ``frame_numbers``,
``timestamps_ms``) and prints one JSON object: what was sent and what librealsense kept.

librealsense's recorder stamps each bag record with the wall-clock time the frame reached it
(since the recording started), so frames are paced (--pace-s) as a camera would deliver them;
the image header keeps the frame's own timestamp (--t0-ms, --period-ms, in ms).
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np


def load_libusb() -> None:
    """The wheel links against libusb-1.0 without shipping it: load libusb-package's copy."""
    try:
        import libusb_package

        path = libusb_package.get_library_path()
    except ImportError:
        path = None
    path = path or ctypes.util.find_library("usb-1.0")
    if path is None:
        sys.exit("libusb-1.0 not found: install libusb-1.0-0 or the libusb-package wheel")
    ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


def sha256(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def depth_images(n: int, width: int, height: int, seed: int, depth_units: float) -> np.ndarray:
    """n depth images (raw units): a tilted plane 0.3-0.5 m away with a bump, noise of a few
    units, and ~5% invalid (0) pixels; different in every frame."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:height, 0:width]
    out = np.empty((n, height, width), np.uint16)
    for i in range(n):
        z = 0.3 + 0.2 * u / width + 0.02 * i
        r2 = (u - width * (0.3 + 0.05 * i)) ** 2 + (v - height / 2) ** 2
        z = z - 0.1 * np.exp(-r2 / (2 * (0.15 * width) ** 2))
        raw = np.round(z / depth_units) + rng.integers(-3, 4, (height, width))
        raw[rng.random((height, width)) < 0.05] = 0
        out[i] = np.clip(raw, 0, 65535).astype(np.uint16)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", type=Path, help="the .bag to write")
    parser.add_argument("--frames", type=int, default=5)
    parser.add_argument("--width", type=int, default=64)
    parser.add_argument("--height", type=int, default=48)
    parser.add_argument("--fx", type=float, default=50.5)
    parser.add_argument("--fy", type=float, default=52.25)
    parser.add_argument("--ppx", type=float, default=31.7)
    parser.add_argument("--ppy", type=float, default=23.3)
    parser.add_argument("--coeffs", type=float, nargs=5, default=[0.0] * 5, metavar="K")
    parser.add_argument("--depth-units", type=float, default=0.0001, help="m per unit")
    parser.add_argument("--fps", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--color", action="store_true", help="add an RGB8 colour stream")
    parser.add_argument("--first-frame-number", type=int, default=1)
    parser.add_argument("--t0-ms", type=float, default=1000.0, help="first frame's timestamp")
    parser.add_argument("--period-ms", type=float, default=1000 / 30)
    parser.add_argument(
        "--domain", default="hardware_clock", help="rs.timestamp_domain of the frames"
    )
    parser.add_argument("--pace-s", type=float, default=0.02, help="wall-clock gap per frame")
    parser.add_argument(
        "--no-device-info", action="store_true", help="no name/serial (a bare software device)"
    )
    args = parser.parse_args()

    load_libusb()
    import pyrealsense2 as rs

    version = rs.__version__ if hasattr(rs, "__version__") else None
    from importlib.metadata import version as dist_version

    version = version or dist_version("pyrealsense2")
    # The recorder's format follows the version: 2.57 writes ROS1 .bag, 2.58 and later .db3.
    db3 = args.bag.suffix == ".db3"
    if version.startswith("2.57.") == db3:
        needs = "2.58 or later (the pinned one)" if db3 else "2.57.x first on PYTHONPATH"
        sys.exit(f"{args.bag.suffix} needs pyrealsense2 {needs}, got {version} ({rs.__file__})")

    w, h, n = args.width, args.height, args.frames
    intr = rs.intrinsics()
    intr.width, intr.height = w, h
    intr.fx, intr.fy, intr.ppx, intr.ppy = args.fx, args.fy, args.ppx, args.ppy
    intr.model = rs.distortion.brown_conrady
    intr.coeffs = list(args.coeffs)

    device = rs.software_device()
    if not args.no_device_info:
        device.register_info(rs.camera_info.name, "Intel RealSense D405")
        device.register_info(rs.camera_info.serial_number, "000000000001")
        device.register_info(rs.camera_info.product_line, "D400")
    depth_sensor = device.add_sensor("Stereo Module")
    stream = rs.video_stream()
    stream.type, stream.index, stream.uid = rs.stream.depth, 0, 0
    stream.width, stream.height, stream.fps = w, h, args.fps
    stream.bpp, stream.fmt, stream.intrinsics = 2, rs.format.z16, intr
    depth_profile = depth_sensor.add_video_stream(stream).as_video_stream_profile()
    depth_sensor.add_read_only_option(rs.option.depth_units, args.depth_units)
    sensors = [(depth_sensor, depth_profile)]
    if args.color:
        color_sensor = device.add_sensor("RGB Camera")
        stream = rs.video_stream()
        stream.type, stream.index, stream.uid = rs.stream.color, 0, 1
        stream.width, stream.height, stream.fps = w, h, args.fps
        stream.bpp, stream.fmt, stream.intrinsics = 3, rs.format.rgb8, intr
        color_profile = color_sensor.add_video_stream(stream).as_video_stream_profile()
        sensors.append((color_sensor, color_profile))

    depth = depth_images(n, w, h, args.seed, args.depth_units)
    color = np.random.default_rng(args.seed + 1).integers(0, 256, (n, h, w, 3), dtype=np.uint8)
    numbers = np.arange(n, dtype=np.int64) + args.first_frame_number
    stamps_ms = args.t0_ms + args.period_ms * np.arange(n)
    domain = getattr(rs.timestamp_domain, args.domain)

    def software_frame(pixels, bpp, profile, number, stamp_ms):
        frame = rs.software_video_frame()
        frame.pixels = pixels
        frame.bpp, frame.stride = bpp, w * bpp
        frame.timestamp, frame.domain = float(stamp_ms), domain
        frame.frame_number, frame.profile = int(number), profile
        return frame

    args.bag.parent.mkdir(parents=True, exist_ok=True)
    recorder = rs.recorder(str(args.bag), device)
    queue = rs.frame_queue(4 * n + 16)  # a consumer nobody reads: big enough to drop nothing
    for sensor, profile in sensors:
        sensor.open(profile)
        sensor.start(queue)
    for i in range(n):
        if i:
            time.sleep(args.pace_s)
        frame = software_frame(depth[i], 2, depth_profile, numbers[i], stamps_ms[i])
        frame.depth_units = args.depth_units
        depth_sensor.on_video_frame(frame)
        if args.color:
            color_sensor.on_video_frame(
                software_frame(color[i], 3, color_profile, numbers[i], stamps_ms[i])
            )
    for sensor, _ in sensors:
        sensor.stop()
        sensor.close()
    recorder.pause()
    del recorder, device  # the bag is finished when the recorder is destroyed

    # What the file holds, by librealsense's own reader (depth sensor only: no syncer).
    kept: list[dict] = []
    playback = rs.context().load_device(str(args.bag)).as_playback()
    playback.set_real_time(False)
    sensor, profiles = next(
        (s, p)
        for s in playback.query_sensors()
        if (p := [p for p in s.get_stream_profiles() if p.stream_type() == rs.stream.depth])
    )

    def on_frame(frame):
        data = np.asanyarray(frame.get_data())
        kept.append({
            "frame_number": frame.get_frame_number(),
            "timestamp_ms": frame.get_timestamp(),
            "depth_units": frame.as_depth_frame().get_units(),
            "sha256": sha256(data),
        })  # fmt: skip

    sensor.open(profiles)
    sensor.start(on_frame)
    deadline = time.monotonic() + 30
    while playback.current_status() != rs.playback_status.stopped or not kept:
        if time.monotonic() > deadline:
            sys.exit(f"{args.bag}: librealsense playback did not finish")
        time.sleep(0.02)
    sensor.stop()
    sensor.close()
    played_intr = profiles[0].as_video_stream_profile().get_intrinsics()

    npz = args.bag.with_suffix(".npz")
    arrays = {"depth": depth, "frame_numbers": numbers, "timestamps_ms": stamps_ms}
    np.savez(npz, **arrays, **({"color": color} if args.color else {}))
    json.dump(
        {
            "bag": str(args.bag),
            "npz": str(npz),
            "pyrealsense2": version,
            "depth_units": args.depth_units,
            "intrinsics": {
                "width": w,
                "height": h,
                "fx": args.fx,
                "fy": args.fy,
                "ppx": args.ppx,
                "ppy": args.ppy,
                "coeffs": list(args.coeffs),
            },
            "played_intrinsics": {
                "width": played_intr.width,
                "height": played_intr.height,
                "fx": played_intr.fx,
                "fy": played_intr.fy,
                "ppx": played_intr.ppx,
                "ppy": played_intr.ppy,
                "coeffs": list(played_intr.coeffs),
            },
            "color": args.color,
            "sent": [
                {"frame_number": int(k), "timestamp_ms": float(t), "sha256": sha256(d)}
                for k, t, d in zip(numbers, stamps_ms, depth, strict=True)
            ],
            "kept": kept,
        },
        sys.stdout,
        indent=1,
    )
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
