"""Our bag reader and ingestion on bags written by librealsense's OWN recorder, not ours.

pyrealsense2 >= 2.58 records only ROS2 .db3, so pyrealsense2 2.57 (the last to record ROS1 .bag)
is installed beside the pinned one, into a cache folder outside the repository, and records
from an ``rs.software_device`` in a subprocess (tests/librealsense_recorder.py): the two
versions cannot share one process. The recorder differs from our writer in what it writes:
file version 4, no ``/device_0/info`` for a bare software device, a Frames_Queue_Size option,
per-frame metadata topics, ``tf/1``, records stamped with wall-clock arrival time (the image
header keeps the frame's own timestamp), and frame numbers as the camera gave them (from 0 here).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from tdcr_mdn.capture.bag import StreamIntrinsics, read_depth_frames
from tdcr_mdn.capture.raw import CameraRecord
from tdcr_mdn.ingest.pointcloud import BoundingBox, bag_to_points, deproject, transform_points
from tdcr_mdn.ingest.shard import IngestOptions, ingest_shard

PYREALSENSE2 = "2.57.7.10387"  # the last release whose rs.recorder writes ROS1 .bag
RECORDER = Path(__file__).with_name("librealsense_recorder.py")
TIME_TOLERANCE_S = 1e-6  # the bag stamps are ROS times made from double seconds


def _cache_dir() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "tdcr-mdn" / f"pyrealsense2-{PYREALSENSE2}"


def _installed(target: Path) -> bool:
    return (target / "pyrealsense2").is_dir() and (
        target / f"pyrealsense2-{PYREALSENSE2}.dist-info"
    ).is_dir()


@pytest.fixture(scope="session")
def pyrealsense2_257() -> Path:
    """A folder holding pyrealsense2 2.57 (for PYTHONPATH), installed once and reused."""
    target = _cache_dir()
    if _installed(target):
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    # Installed to a private folder and renamed: a parallel run never sees half an install.
    tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}."))
    try:
        command = [sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
        command += ["--no-deps", "--target", str(tmp), f"pyrealsense2=={PYREALSENSE2}"]
        try:
            proc = subprocess.run(command, capture_output=True, text=True, timeout=600)
        except subprocess.TimeoutExpired:
            pytest.skip(f"pip install pyrealsense2=={PYREALSENSE2} timed out (no network?)")
        if proc.returncode != 0:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            pytest.skip(
                f"cannot install pyrealsense2=={PYREALSENSE2} (needs PyPI): " + " | ".join(tail)
            )
        if target.exists() and not _installed(target):
            shutil.rmtree(target)  # a broken leftover
        try:
            tmp.rename(target)
        except OSError:
            if not _installed(target):  # else another run installed it meanwhile
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def record(site: Path, bag: Path, *args: str) -> tuple[dict, dict[str, np.ndarray]]:
    """Run the recorder script with pyrealsense2 2.57 first on the path; its JSON and arrays."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site), env.get("PYTHONPATH")]))
    proc = subprocess.run(
        [sys.executable, str(RECORDER), str(bag), *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=bag.parent,
        timeout=120,
    )
    assert proc.returncode == 0, f"recorder failed:\n{proc.stderr}"
    info = json.loads(proc.stdout)
    assert info["pyrealsense2"] == PYREALSENSE2
    with np.load(info["npz"]) as npz:
        arrays = {k: npz[k] for k in npz.files}
    return info, arrays


def _intrinsics(info: dict) -> StreamIntrinsics:
    values = dict(info["intrinsics"])
    values["coeffs"] = tuple(values["coeffs"])
    return StreamIntrinsics(**values)


@pytest.fixture(scope="module")
def depth_only(pyrealsense2_257, tmp_path_factory) -> tuple[Path, dict, dict]:
    """A bare software device (no name or serial), D405 units, frames numbered from 0 at 0 ms."""
    bag = tmp_path_factory.mktemp("librealsense") / "depth_only.bag"
    info, arrays = record(
        pyrealsense2_257, bag,
        "--frames", "5", "--width", "64", "--height", "48", "--depth-units", "0.0001",
        "--fx", "50.5", "--fy", "52.25", "--ppx", "31.7", "--ppy", "23.3",
        "--first-frame-number", "0", "--t0-ms", "0", "--seed", "1", "--no-device-info",
    )  # fmt: skip
    return bag, info, arrays


@pytest.fixture(scope="module")
def depth_color(pyrealsense2_257, tmp_path_factory) -> tuple[Path, dict, dict]:
    """A D405-like device with depth and colour sensors, D435 units, Brown-Conrady distortion,
    global-time (epoch ms) timestamps as a real recording has, frames numbered from 1."""
    bag = tmp_path_factory.mktemp("librealsense") / "depth_color.bag"
    info, arrays = record(
        pyrealsense2_257, bag, "--color",
        "--frames", "6", "--width", "424", "--height", "240", "--depth-units", "0.001",
        "--fx", "211.5", "--fy", "211.25", "--ppx", "212.3", "--ppy", "119.7",
        "--coeffs", "0.01", "-0.02", "0.001", "0.0005", "0.003",
        "--first-frame-number", "1", "--t0-ms", "1765000000000.5", "--domain", "global_time",
        "--seed", "2",
    )  # fmt: skip
    return bag, info, arrays


@pytest.mark.parametrize("recording", ["depth_only", "depth_color"])
def test_every_kept_frame_reads_back_bit_exact_with_units_and_intrinsics(recording, request):
    bag, info, arrays = request.getfixturevalue(recording)
    sent = {s["frame_number"]: s for s in info["sent"]}
    index = {int(k): i for i, k in enumerate(arrays["frame_numbers"])}
    kept = [k["frame_number"] for k in info["kept"]]  # as librealsense 2.57 plays the bag back
    # The notes say librealsense drops the first frame of a depth+colour pair. This recorder
    # kept every frame in every run here; the drop seen is a playback pipeline with both streams
    # enabled (its syncer never delivers depth frame 1), which read_depth_frames avoids by
    # enabling depth only. So allow the recorder that one loss, but whatever it kept must be
    # the sent frames, in order, unchanged, and our reader must return exactly those.
    missing = set(sent) - set(kept)
    assert missing <= ({min(sent)} if info["color"] else set()), f"recorder lost {missing}"
    assert kept == sorted(set(kept)) and set(kept) <= set(sent)
    for k in info["kept"]:
        assert k["sha256"] == sent[k["frame_number"]]["sha256"]

    frames = list(read_depth_frames(bag))
    assert [f.frame_number for f in frames] == kept  # no frame lost or renumbered by our reader
    expected_intr = _intrinsics(info)
    for frame in frames:
        i = index[frame.frame_number]
        assert frame.depth.dtype == np.uint16
        np.testing.assert_array_equal(frame.depth, arrays["depth"][i])
        assert frame.depth_units == info["depth_units"]
        for field in ("width", "height"):
            assert getattr(frame.intrinsics, field) == getattr(expected_intr, field)
        for field in ("fx", "fy", "ppx", "ppy"):
            got, want = getattr(frame.intrinsics, field), getattr(expected_intr, field)
            assert np.float32(got) == np.float32(want), field
        np.testing.assert_array_equal(
            np.float32(frame.intrinsics.coeffs), np.float32(expected_intr.coeffs)
        )
        # The image header keeps the frame's own timestamp (ms); only the record is stamped
        # with the arrival time.
        assert abs(frame.time_s - arrays["timestamps_ms"][i] / 1000) < TIME_TOLERANCE_S


def test_ingest_shard_on_a_librealsense_bag(depth_color):
    bag, info, arrays = depth_color
    frames = list(read_depth_frames(bag))
    assert len(frames) >= 5
    times = [f.time_s for f in frames]  # windows from what the bag holds, as decimals
    windows = {10: (times[1], times[2]), 11: (times[4], times[-1])}
    captures = pd.DataFrame(
        {
            "capture_id": [10, 11],
            "config_id": [3, 4],
            "start_id": [0, 0],
            "shard": [0, 0],
            "t_start": [round(w[0], 6) for w in windows.values()],
            "t_end": [round(w[1], 6) for w in windows.values()],
        }
    )
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_euler("xyz", [100, 5, -80], degrees=True).as_matrix()
    transform[:3, 3] = [0.35, 0.02, 0.12]
    intr, units = _intrinsics(info), info["depth_units"]
    index = {int(k): i for i, k in enumerate(arrays["frame_numbers"])}
    clouds = [
        transform_points(deproject(arrays["depth"][index[f.frame_number]], intr, units), transform)
        for f in frames
    ]
    every = np.concatenate(clouds)
    crop = BoundingBox(np.percentile(every, 15, axis=0), np.percentile(every, 85, axis=0))
    cameras = [CameraRecord("cam", "000000000001", {0: bag.name}, transform)]

    points, stats = ingest_shard(bag.parent, captures, cameras, 0, IngestOptions(crop))

    in_window = {10: [1, 2], 11: list(range(4, len(frames)))}
    assert stats.frames == len(frames)
    assert stats.frames_outside_windows == len(frames) - sum(map(len, in_window.values()))
    assert stats.points_in_frames == sum(len(clouds[j]) for js in in_window.values() for j in js)
    assert 0 < stats.points_dropped_by_crop < stats.points_in_frames
    assert set(points["capture_id"]) == {10, 11}
    for capture, config in ((10, 3), (11, 4)):
        expected = np.concatenate(
            [c[crop.contains(c)] for c in map(clouds.__getitem__, in_window[capture])]
        )
        got = points[points["capture_id"] == capture]
        assert got["config_id"].eq(config).all()
        np.testing.assert_allclose(
            got[["x", "y", "z"]].to_numpy(np.float64),
            expected.astype(np.float32),
            rtol=0,
            atol=1e-6,
        )


def test_bag_to_points_on_a_depth_only_librealsense_bag(depth_only):
    bag, info, arrays = depth_only
    intr, units = _intrinsics(info), info["depth_units"]
    points, summary = bag_to_points(str(bag))
    expected = np.concatenate([deproject(d, intr, units) for d in arrays["depth"]])
    np.testing.assert_allclose(points, expected, rtol=0, atol=1e-9)
    assert summary["frames_read"] == summary["frames_used"] == len(arrays["depth"])
    assert summary["points"] == len(expected) and summary["depth_scale"] == 0.0001
    assert summary["intrinsics"] == dict(info["intrinsics"])
    # librealsense numbers this camera's frames from 0: frame 0 is a frame like any other
    first, summary = bag_to_points(str(bag), frame_number=0)
    assert summary["frames_used"] == 1
    np.testing.assert_allclose(first, deproject(arrays["depth"][0], intr, units), atol=1e-9)
