"""A small ROS bag 2.0 reader of the tests' own, independent of the library's: it checks a
bag's structure (bag header, index section, chunks, index entries) and returns its
connections and messages."""

from __future__ import annotations

import struct
from pathlib import Path

import lz4.frame


def _header_fields(data: bytes) -> dict[str, bytes]:
    fields, pos = {}, 0
    while pos < len(data):
        (n,) = struct.unpack_from("<I", data, pos)
        name, _, value = data[pos + 4 : pos + 4 + n].partition(b"=")
        fields[name.decode()] = value
        pos += 4 + n
    return fields


def _records(data: bytes, pos: int = 0, end: int | None = None):
    end = len(data) if end is None else end
    while pos < end:
        (hlen,) = struct.unpack_from("<I", data, pos)
        header = _header_fields(data[pos + 4 : pos + 4 + hlen])
        (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
        start = pos + 8 + hlen
        yield pos, header, data[start : start + dlen]
        pos = start + dlen


def parse_bag(path: Path) -> dict:
    """A small independent ROS bag 2.0 reader: checks the structure, returns the messages."""
    data = path.read_bytes()
    assert data[:13] == b"#ROSBAG V2.0\n"
    (_, bag_header, padding), *_ = _records(data, 13, 14)
    (header_len,) = struct.unpack_from("<I", data, 13)
    assert bag_header["op"] == b"\x03" and 8 + header_len + len(padding) == 4096
    index_pos = struct.unpack("<Q", bag_header["index_pos"])[0]
    connections, chunk_infos = {}, []
    for _, header, payload in _records(data, index_pos):
        if header["op"] == b"\x07":
            conn = struct.unpack("<I", header["conn"])[0]
            connections[conn] = {k: v.decode() for k, v in _header_fields(payload).items()}
            assert connections[conn]["topic"] == header["topic"].decode()
        else:
            assert header["op"] == b"\x06"
            chunk_infos.append(struct.unpack("<Q", header["chunk_pos"])[0])
    assert len(connections) == struct.unpack("<I", bag_header["conn_count"])[0]
    assert len(chunk_infos) == struct.unpack("<I", bag_header["chunk_count"])[0] > 0
    messages = {c["topic"]: [] for c in connections.values()}
    compressions, lz4_flags = set(), set()
    chunk = b""
    for pos, header, payload in _records(data, 13 + 4096, index_pos):
        if header["op"] == b"\x05":
            assert pos in chunk_infos
            compressions.add(header["compression"].decode())
            if header["compression"] == b"lz4":
                lz4_flags.add(payload[:7])  # magic, FLG, BD, header checksum
                chunk = lz4.frame.decompress(payload)
            else:
                chunk = payload
            assert len(chunk) == struct.unpack("<I", header["size"])[0]
        else:  # the index of the chunk just read: each entry points at its message record
            assert header["op"] == b"\x04"
            conn = struct.unpack("<I", header["conn"])[0]
            for sec, nsec, offset in struct.iter_unpack("<III", payload):
                (_, record, message), *_ = _records(chunk, offset, offset + 1)
                assert record["op"] == b"\x02"
                assert struct.unpack("<I", record["conn"])[0] == conn
                assert record["time"] == struct.pack("<II", sec, nsec)
                messages[connections[conn]["topic"]].append(((sec, nsec), message))
    return {
        "connections": connections,
        "messages": messages,
        "compressions": compressions,
        "lz4_flags": lz4_flags,
    }
