"""Recordings are read without a dropped frame, and a bad recording fails fast and clearly.

A reader late after playback starts, several readers on a saturated CPU, a lost frame, corrupt
and truncated files (through the command line, in a subprocess with a timeout so a hang fails the
test instead of blocking the suite), a librealsense call that never returns, and bag-to-points
refusing to overwrite its input; and a .db3 that is not a RealSense recording, truncated, or
without depth. Recordings are tiny: our writer's .bag, librealsense 2.59's own .db3 (recorded here
in-process, tests/librealsense_recorder.py, the pinned pyrealsense2) and 2.57's own .bag (a
committed fixture, tests/data/).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sqlite3
import struct
import subprocess
import sys
import time
from pathlib import Path

import lz4.frame
import numpy as np
import pandas as pd
import pytest
from librealsense_recorder import noisy_depth, record

from tdcr_mdn.capture import playback, rosbag1
from tdcr_mdn.capture.bag_writer import RealSenseBagWriter
from tdcr_mdn.capture.playback import read_depth_frames
from tdcr_mdn.capture.raw import (
    CameraRecord,
    read_cameras_yaml,
    read_captures_csv,
    validate_raw_directory,
    write_cameras_yaml,
    write_captures_csv,
)
from tdcr_mdn.capture.realsense import StreamIntrinsics
from tdcr_mdn.capture.recording import check_recording, locate_fault
from tdcr_mdn.errors import TdcrError
from tdcr_mdn.ingest.pointcloud import BoundingBox
from tdcr_mdn.ingest.shard import IngestOptions, ingest_shard
from tdcr_mdn.native import import_pyrealsense2

DATA = Path(__file__).with_name("data")
CLI = str(Path(sys.executable).with_name("tdcr-mdn"))
W, H = 32, 24
INTR = StreamIntrinsics(W, H, 30.5, 30.25, 15.5, 11.5)
FPS = 30
N_FRAMES = 24  # 0.8 s of recording at 30 fps
LATE_S = 1.2  # longer than the whole recording: real-time playback would keep only the last


def write_bag(path: Path, n: int = N_FRAMES, chunk_bytes: int | None = None, seed: int = 0):
    """n frames of noisy depth and colour (hardly compressible: every chunk holds real data),
    at 30 fps from 0 s; chunk_bytes: flush chunks at this size (several chunks in a tiny bag)."""
    rng = np.random.default_rng(seed)
    with pytest.MonkeyPatch.context() as patch:
        if chunk_bytes is not None:
            patch.setattr(rosbag1, "CHUNK_BYTES", chunk_bytes)
        with RealSenseBagWriter(path, serial="1", depth=INTR, color=INTR, fps=FPS) as writer:
            for k in range(n):
                depth = rng.integers(1000, 4000, (H, W), dtype=np.uint16)
                color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
                writer.write(k / FPS, depth, color)
    return path


def record_db3(path: Path, frames: int, pace_s: float) -> dict:
    """A .db3 recorded by librealsense itself (the pinned pyrealsense2) from a software device,
    in this process: depth (0.1 mm units) and colour, frames from 1 at 1 s, 30 fps."""
    return record(path, noisy_depth(frames, W, H, 0, 0.0001), INTR, color=True, pace_s=pace_s)


@pytest.fixture(scope="module")
def writer_bag(tmp_path_factory) -> Path:
    return write_bag(tmp_path_factory.mktemp("rec") / "writer.bag")


@pytest.fixture(scope="module")
def sdk_db3(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "sdk.db3"
    info = record_db3(path, N_FRAMES, 1 / FPS)
    assert len(info["kept"]) == N_FRAMES
    return path


@pytest.fixture(scope="module")
def sdk_bag(tmp_path_factory) -> Path:
    """librealsense 2.57's own .bag with depth and colour (tests/data/make_librealsense_bags.py)."""
    path = tmp_path_factory.mktemp("rec") / "sdk.bag"
    shutil.copyfile(DATA / "librealsense257_depth_color.bag", path)
    return path


FRAMES = {"writer_bag": N_FRAMES, "sdk_db3": N_FRAMES, "sdk_bag": 6}


def _numbers(path: Path) -> list[int]:
    return [f.frame_number for f in read_depth_frames(path)]


class _Pyrealsense2:
    """pyrealsense2 with ``pipeline`` replaced by a wrapper class around the real one."""

    def __init__(self, pipeline: type) -> None:
        self._rs = import_pyrealsense2()
        self.pipeline = pipeline

    def __getattr__(self, name: str):
        return getattr(self._rs, name)

    def pipeline_wrapper(self, pipe):
        return self._rs.pipeline_wrapper(pipe.real)


class _Pipeline:
    """A real pipeline; subclasses make it late or lossy."""

    def __init__(self) -> None:
        self.real = import_pyrealsense2().pipeline()

    def __getattr__(self, name: str):
        return getattr(self.real, name)


class _LatePipeline(_Pipeline):
    """The reader comes back LATE_S after playback started, as a loaded machine's would."""

    def start(self, config):
        profile = self.real.start(config)
        time.sleep(LATE_S)
        return profile


class _LossyPipeline(_Pipeline):
    """Loses the second frame between playback and the reader."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def try_wait_for_frames(self, timeout_ms: int):
        ok, frames = self.real.try_wait_for_frames(timeout_ms)
        if ok:
            self.calls += 1
            if self.calls == 2:
                ok, frames = self.real.try_wait_for_frames(timeout_ms)
        return ok, frames


# -- every frame, always -------------------------------------------------------------------------


@pytest.mark.parametrize("recording", ["writer_bag", "sdk_db3", "sdk_bag"])
def test_a_reader_late_after_start_loses_no_frame(recording, request, monkeypatch):
    path = request.getfixturevalue(recording)
    expected = _numbers(path)
    assert len(expected) == FRAMES[recording]
    monkeypatch.setattr(playback, "import_pyrealsense2", lambda: _Pyrealsense2(_LatePipeline))
    assert _numbers(path) == expected


@pytest.mark.parametrize(
    ("recording", "first_missing"),
    [("writer_bag", r"frame #2 at 0\.033333 s"), ("sdk_db3", r"frame #2 at 1\.033333 s")],
)
def test_a_lost_frame_is_an_error_naming_it(recording, first_missing, request, monkeypatch):
    path = request.getfixturevalue(recording)
    monkeypatch.setattr(playback, "import_pyrealsense2", lambda: _Pyrealsense2(_LossyPipeline))
    got = []
    with pytest.raises(TdcrError) as error:
        got.extend(read_depth_frames(path))
    message = str(error.value)
    assert message.startswith(f"{path}: {N_FRAMES - 1} of {N_FRAMES} depth frames delivered")
    assert re.search(f"first missing: {first_missing}", message)
    assert "\n" not in message and len(got) == N_FRAMES - 1


STRESS = """
import json, os, sys, threading
os.sched_setaffinity(0, {int(sys.argv[1])})
os.nice(10)  # the busy processes beside it win every contest for the core
from tdcr_mdn.capture.playback import read_depth_frames
got = {}
def read(path):
    try:
        got[path] = [f.frame_number for f in read_depth_frames(path)]
    except Exception as error:
        got[path] = str(error)
threads = [threading.Thread(target=read, args=(path,)) for path in sys.argv[2:]]
for thread in threads:
    thread.start()
for thread in threads:
    thread.join()
print(json.dumps(got))
"""
BUSY = "import os, sys; os.sched_setaffinity(0, {int(sys.argv[1])})\nwhile True: pass"


def test_concurrent_reads_on_a_saturated_cpu_lose_nothing(tmp_path):
    """Five whole recordings read at once by threads of one process, niced and pinned to one
    core that three busy processes keep saturated: each reader is late again and again (with
    set_real_time after start() most reads lost their first frames here)."""
    bags = [str(write_bag(tmp_path / f"b{k}.bag", n=30, seed=k)) for k in range(5)]
    core = str(min(os.sched_getaffinity(0)))
    busy = [subprocess.Popen([sys.executable, "-c", BUSY, core]) for _ in range(3)]
    try:
        proc = subprocess.run(
            [sys.executable, "-c", STRESS, core, *bags],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        for process in busy:
            process.kill()
            process.wait()
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == {bag: list(range(1, 31)) for bag in bags}


# -- corrupt recordings --------------------------------------------------------------------------


def _layout(data: bytes) -> list[tuple[int, int, int, int]]:
    """(position, op, data start, data end) of every top-level record after the magic."""
    out, pos = [], 13
    while pos < len(data):
        (header_len,) = struct.unpack_from("<I", data, pos)
        header, fields_at = data[pos + 4 : pos + 4 + header_len], 0
        op = None
        while fields_at < len(header):
            (n,) = struct.unpack_from("<I", header, fields_at)
            name, _, value = header[fields_at + 4 : fields_at + 4 + n].partition(b"=")
            op = value[0] if name == b"op" else op
            fields_at += 4 + n
        (data_len,) = struct.unpack_from("<I", data, pos + 4 + header_len)
        start = pos + 8 + header_len
        out.append((pos, op, start, start + data_len))
        pos = start + data_len
    return out


def _flip(data: bytes, at: int, n: int) -> bytes:
    return data[:at] + bytes(b ^ 0xFF for b in data[at : at + n]) + data[at + n :]


def _chunks(data: bytes) -> list[tuple[int, int, int, int]]:
    return [r for r in _layout(data) if r[1] == 0x05]


def _index_pos(data: bytes) -> int:
    return next(r[0] for r in _layout(data) if r[1] in (0x06, 0x07))


# name -> (how to break the bytes, what the one line must say)
CORRUPTIONS = {
    "16 bytes flipped in a chunk's data": (
        lambda d: _flip(d, (_chunks(d)[2][2] + _chunks(d)[2][3]) // 2, 16),
        r"depth frames delivered; the file is damaged: .*chunk 2 at byte \d+: its lz4 data",
    ),
    "4 KB flipped in a chunk's data": (
        lambda d: _flip(d, _chunks(d)[3][2] + 100, 4096),
        r"depth frames delivered; the file is damaged: .*chunk 3 at byte \d+",
    ),
    "a chunk's record header flipped": (
        lambda d: _flip(d, _chunks(d)[2][0], 4),
        r"corrupt ROS bag: the record after chunk 1 at byte \d+: a header length",
    ),
    "an index record after a chunk flipped": (
        lambda d: _flip(d, _chunks(d)[1][3] + 20, 16),
        r"corrupt ROS bag: .*after chunk 1",
    ),
    "a connection record of the index section flipped": (
        lambda d: _flip(d, _index_pos(d) + 8, 16),
        r"corrupt ROS bag: index-section record at byte \d+",
    ),
    "a chunk-info record flipped": (
        lambda d: _flip(d, _layout(d)[-1][0] + 30, 8),
        r"corrupt ROS bag: ",
    ),
    "the bag header's index_pos flipped": (
        lambda d: _flip(d, 13 + 4 + 4 + len("index_pos="), 3),
        r"corrupt ROS bag: the file is truncated: the index starts at byte \d+",
    ),
    "truncated inside the bag header": (lambda d: d[:100], r"corrupt ROS bag: the bag header"),
    "truncated inside a chunk": (
        lambda d: d[: _chunks(d)[2][2] + 50],
        r"corrupt ROS bag: the file is truncated",
    ),
    "truncated at the index": (
        lambda d: d[: _index_pos(d)],
        r"corrupt ROS bag: the file is truncated",
    ),
    "truncated inside the index": (
        lambda d: d[: _index_pos(d) + 100],
        r"corrupt ROS bag: index-section record .*\(the file is truncated\)",
    ),
    "truncated by one byte": (lambda d: d[:-1], r"\(the file is truncated\)"),
    "a chunk's end broken (5 bytes gone)": (
        lambda d: d[: _chunks(d)[1][3] - 5] + d[_chunks(d)[1][3] :],
        r"corrupt ROS bag: .*(after chunk 1|chunk 2)",
    ),
    "a chunk's data length too long": (
        lambda d: (
            d[: _chunks(d)[1][2] - 4]
            + struct.pack("<I", _chunks(d)[1][3] - _chunks(d)[1][2] + 7)
            + d[_chunks(d)[1][2] :]
        ),
        r"corrupt ROS bag: .*chunk",
    ),
    "an empty file": (lambda d: b"", r"not a readable RealSense recording \(an empty file\)"),
}


@pytest.fixture(scope="module")
def chunked_bag(tmp_path_factory) -> bytes:
    """The bytes of a bag of 24 frames in 8 LZ4 chunks."""
    path = write_bag(tmp_path_factory.mktemp("chunked") / "c.bag", chunk_bytes=8000)
    data = path.read_bytes()
    assert len(_chunks(data)) >= 6
    return data


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_a_corrupt_recording_fails_fast_with_one_line(case, chunked_bag, tmp_path):
    breaking, message = CORRUPTIONS[case]
    path = tmp_path / "broken.bag"
    path.write_bytes(breaking(chunked_bag))
    out = tmp_path / "points.ply"
    proc = subprocess.run(
        [CLI, "bag-to-points", str(path), str(out)], capture_output=True, text=True, timeout=60
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr or proc.stdout
    assert len(lines) == 1 and lines[0].startswith(f"tdcr-mdn: error: {path}: "), proc.stderr
    assert re.search(message, lines[0]), lines[0]
    assert not out.exists() and proc.stdout == ""


@pytest.fixture(scope="module")
def uncompressed_bag(tmp_path_factory) -> Path:
    """Depth only, uncompressed chunks: 3 frames."""
    path = tmp_path_factory.mktemp("rec") / "none.bag"
    with RealSenseBagWriter(path, serial="1", depth=INTR, color=None, compression="none") as w:
        for k in range(3):
            w.write(k / FPS, np.full((H, W), 1000 + k, np.uint16))
    return path


@pytest.mark.parametrize(
    ("recording", "kind", "frames"),
    [
        ("writer_bag", "ROS bag", N_FRAMES),
        ("uncompressed_bag", "ROS bag", 3),
        ("chunked", "ROS bag", N_FRAMES),
        ("sdk_db3", "rosbag2 SQLite", N_FRAMES),
        ("sdk_bag", "ROS bag", FRAMES["sdk_bag"]),
    ],
)
def test_valid_recordings_pass_the_check(recording, kind, frames, request, tmp_path):
    if recording == "chunked":
        path = tmp_path / "c.bag"
        path.write_bytes(request.getfixturevalue("chunked_bag"))
    else:
        path = request.getfixturevalue(recording)
    index = check_recording(path)
    assert index.kind == kind and locate_fault(path) is None
    assert index.depth_frames() == len(_numbers(path)) == frames


def _sqlite(path: Path, *statements: str) -> None:
    with sqlite3.connect(path) as con:
        for statement in statements:
            con.execute(statement)
    con.close()


ROSBAG2_TABLES = (
    "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, "
    "serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL)",
    "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, "
    "timestamp INTEGER NOT NULL, data BLOB NOT NULL)",
)


def _bad_db3(case: str, sdk_db3: Path, path: Path) -> None:
    data = sdk_db3.read_bytes()
    if case == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif case == "pages flipped":
        path.write_bytes(_flip(data, 4096 + 16, 64))
    elif case == "empty":
        path.write_bytes(b"")
    elif case == "text":
        path.write_text("topics,messages\n")
    elif case == "another SQLite database":
        _sqlite(path, "CREATE TABLE points(x REAL, y REAL)", "INSERT INTO points VALUES (1, 2)")
    elif case == "a rosbag2 of another robot":
        _sqlite(
            path,
            *ROSBAG2_TABLES,
            "INSERT INTO topics VALUES (1, '/chatter', 'std_msgs/msg/String', 'cdr', '')",
            "INSERT INTO messages VALUES (1, 1, 1000, x'000100000600000068656c6c6f00')",
        )
    elif case == "without depth":
        # librealsense's own recording with its depth stream's topics removed: colour only
        path.write_bytes(data)
        depth = "SELECT id FROM topics WHERE name LIKE '/device_0/sensor_0/Depth_0%'"
        _sqlite(
            path,
            f"DELETE FROM messages WHERE topic_id IN ({depth})",
            "DELETE FROM topics WHERE name LIKE '/device_0/sensor_0/Depth_0%'",
        )
        assert check_recording(path).depth_topics == {}


BAD_DB3 = {
    "truncated": r"corrupt rosbag2 SQLite: ",
    "pages flipped": r"corrupt rosbag2 SQLite: ",
    "empty": r"not a readable RealSense recording \(an empty file\)",
    "text": r"not a readable RealSense recording \(neither a ROS bag 2\.0 nor a rosbag2 SQLite",
    "another SQLite database": r"not a RealSense recording: an SQLite file without rosbag2's",
    "a rosbag2 of another robot": (
        r"not a RealSense recording: a rosbag2 SQLite without librealsense's /device_N/ topics "
        r"\(topics: /chatter\)"
    ),
    "without depth": r"the rosbag2 SQLite holds no depth stream \(no /device_\*/sensor_\*/Depth_",
}


@pytest.mark.parametrize("case", list(BAD_DB3))
def test_a_bad_db3_is_one_line_and_nothing_written(case, sdk_db3, tmp_path):
    path = tmp_path / f"{case.replace(' ', '_')}.db3"
    _bad_db3(case, sdk_db3, path)
    out = tmp_path / "points.ply"
    proc = subprocess.run(
        [CLI, "bag-to-points", str(path), str(out)], capture_output=True, text=True, timeout=60
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr or proc.stdout
    assert len(lines) == 1 and lines[0].startswith(f"tdcr-mdn: error: {path}: "), proc.stderr
    assert re.search(BAD_DB3[case], lines[0]), lines[0]
    assert not out.exists() and proc.stdout == ""
    with pytest.raises(TdcrError, match=re.escape(f"{path}: ")) as error:
        list(read_depth_frames(path))  # the library says the same, as one line
    assert "\n" not in str(error.value)


def test_the_check_reads_headers_and_the_index_but_no_chunk(chunked_bag, tmp_path, monkeypatch):
    """The cheap pass decompresses no chunk (the thorough pass does), so it costs the headers'
    and the index's reading, whatever the frames hold."""
    path = tmp_path / "c.bag"
    path.write_bytes(chunked_bag)

    def refuse(data):
        raise AssertionError("a chunk was decompressed")

    monkeypatch.setattr(lz4.frame, "decompress", refuse)
    assert check_recording(path).depth_frames() == N_FRAMES
    with pytest.raises(AssertionError, match="a chunk was decompressed"):
        locate_fault(path)


# -- a librealsense call that never returns ------------------------------------------------------

HANG = """
import sys, time
from tdcr_mdn.capture import playback
real = playback.import_pyrealsense2()

class Pipeline:
    def __init__(self):
        self.real = real.pipeline()
    def start(self, config):
        time.sleep(600)  # as librealsense spinning on a corrupt file

class Rs:
    pipeline = Pipeline
    def __getattr__(self, name):
        return getattr(real, name)
    def pipeline_wrapper(self, pipe):
        return real.pipeline_wrapper(pipe.real)

playback.import_pyrealsense2 = Rs
playback.CALL_LIMIT_S = 1.0
list(playback.read_depth_frames(sys.argv[1]))
"""


def test_a_hung_librealsense_call_ends_the_process_with_one_line(writer_bag):
    proc = subprocess.run(
        [sys.executable, "-c", HANG, str(writer_bag)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"tdcr-mdn: error: {writer_bag}: librealsense did not return from opening the "
        "recording within 1 s"
    )


# -- ingestion -----------------------------------------------------------------------------------


def _shard(tmp_path: Path) -> tuple[pd.DataFrame, list[CameraRecord], IngestOptions]:
    write_bag(tmp_path / "c.bag")
    captures = pd.DataFrame(
        {
            "capture_id": [0, 1],
            "config_id": [0, 1],
            "start_id": [0, 0],
            "shard": [0, 0],
            "t_start": [0.0, 0.4],
            "t_end": [0.3, 0.8],
        }
    )
    cameras = [CameraRecord("c", "1", {0: "c.bag"}, np.eye(4))]
    return captures, cameras, IngestOptions(BoundingBox(np.full(3, -9.0), np.full(3, 9.0)))


def test_ingestion_names_the_bag_for_a_truncated_or_lossy_read(tmp_path, monkeypatch):
    captures, cameras, options = _shard(tmp_path)
    points, stats = ingest_shard(tmp_path, captures, cameras, 0, options)
    assert stats.frames == N_FRAMES and set(points["capture_id"]) == {0, 1}
    data = (tmp_path / "c.bag").read_bytes()
    (tmp_path / "c.bag").write_bytes(data[: len(data) // 2])
    with pytest.raises(TdcrError, match=r"c\.bag: corrupt ROS bag: the file is truncated") as e:
        ingest_shard(tmp_path, captures, cameras, 0, options)
    assert "captures.csv" not in str(e.value)
    (tmp_path / "c.bag").write_bytes(data)
    monkeypatch.setattr(playback, "import_pyrealsense2", lambda: _Pyrealsense2(_LatePipeline))
    ingest_shard(tmp_path, captures, cameras, 0, options)  # late, and nothing lost
    monkeypatch.setattr(playback, "import_pyrealsense2", lambda: _Pyrealsense2(_LossyPipeline))
    with pytest.raises(TdcrError, match=rf"c\.bag: {N_FRAMES - 1} of {N_FRAMES} depth frames"):
        ingest_shard(tmp_path, captures, cameras, 0, options)


# -- bag-to-points never overwrites its input ----------------------------------------------------


def test_bag_to_points_refuses_its_input_or_a_folder_as_output(writer_bag, tmp_path):
    bag = tmp_path / "x.bag"
    bag.write_bytes(writer_bag.read_bytes())
    original = bag.read_bytes()
    (tmp_path / "link.bag").symlink_to(bag)
    os.link(bag, tmp_path / "hard.bag")
    (tmp_path / "sub").mkdir()
    cases = [
        ([str(bag), str(bag)], "is the input recording"),
        (["x.bag", "./sub/../x.bag"], "is the input recording"),
        ([str(bag), str(tmp_path / "link.bag")], "is the input recording"),
        ([str(tmp_path / "link.bag"), "hard.bag"], "is the input recording"),
        ([str(bag), str(tmp_path / "sub")], "is a folder"),
    ]
    for args, message in cases:
        proc = subprocess.run(
            [CLI, "bag-to-points", *args], capture_output=True, text=True, cwd=tmp_path, timeout=60
        )
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr
        assert args[1] in proc.stderr
        assert bag.read_bytes() == original
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hard.bag", "link.bag", "sub", "x.bag"]
    assert list((tmp_path / "sub").iterdir()) == []


# -- a .db3 in the raw contract -------------------------------------------------------------------


def test_a_raw_directory_of_db3_recordings_is_ingested(sdk_db3, tmp_path):
    """cameras.yaml names librealsense's own .db3 (as the current SDK records): validated and
    ingested like a .bag; a file that is neither is refused by its key."""
    shutil.copyfile(sdk_db3, tmp_path / "cam.db3")
    times = [f.time_s for f in read_depth_frames(tmp_path / "cam.db3")]
    captures = pd.DataFrame(
        {
            "capture_id": [0, 1],
            "config_id": [0, 1],
            "start_id": [0, 0],
            "shard": [0, 0],
            "t_start": [round(times[0], 6), round(times[12], 6)],
            "t_end": [round(times[11], 6), round(times[-1], 6)],
            "d1": [0.001, 0.002],
        }
    )
    write_captures_csv(tmp_path / "captures.csv", captures)
    write_cameras_yaml(
        tmp_path / "cameras.yaml", [CameraRecord("c", "1", {0: "cam.db3"}, np.eye(4))]
    )
    summary = validate_raw_directory(tmp_path)
    assert summary["captures"] == 2 and summary["bag_bytes"] == sdk_db3.stat().st_size
    cameras = read_cameras_yaml(tmp_path / "cameras.yaml")
    options = IngestOptions(BoundingBox(np.full(3, -9.0), np.full(3, 9.0)))
    points, stats = ingest_shard(
        tmp_path, read_captures_csv(tmp_path / "captures.csv"), cameras, 0, options
    )
    assert stats.frames == N_FRAMES and stats.frames_outside_windows == 0
    assert set(points["capture_id"]) == {0, 1}

    shutil.copyfile(sdk_db3, tmp_path / "cam.sqlite")
    write_cameras_yaml(
        tmp_path / "cameras.yaml", [CameraRecord("c", "1", {0: "cam.sqlite"}, np.eye(4))]
    )
    with pytest.raises(
        TdcrError, match=r"cameras\.c\.bags\.0: 'cam\.sqlite' is not a RealSense recording \(\.bag"
    ):
        read_cameras_yaml(tmp_path / "cameras.yaml")
    override = CameraRecord(
        "c", "1", {0: "cam.db3"}, np.eye(4), {"model": "modified_brown_conrady"}
    )
    write_cameras_yaml(tmp_path / "cameras.yaml", [override])
    with pytest.raises(TdcrError, match=r"cameras\.c\.intrinsics\.model: 'modified_brown_conrady'"):
        read_cameras_yaml(tmp_path / "cameras.yaml")
