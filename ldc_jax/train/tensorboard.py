"""TensorBoard scalars, written straight into an event file.

A training log needs only scalar summaries, and the event-file format for them is
small: a sequence of records, each ``uint64 length, uint32 masked CRC-32C of the length,
the bytes of an ``Event`` protocol buffer, uint32 masked CRC-32C of those bytes``
(little-endian; TensorFlow's ``record_writer``). The ``Event`` and ``Summary`` messages
are encoded here by hand, which keeps TensorBoard, TensorFlow and tensorboardX out of
the training process (tensorboardX imports PyTorch wherever it is installed, which costs
a training run seconds before its first step).
"""

from __future__ import annotations

import os
import socket
import struct
import time
from pathlib import Path


def _crc32c_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1  # Castagnoli, reflected
        table.append(crc)
    return tuple(table)


_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli) of ``data``, as in iSCSI and TFRecord files."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc = _TABLE[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def masked_crc32c(data: bytes) -> int:
    """The CRC that TFRecord files store: rotated right by 15 bits plus a constant."""
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(value: int) -> bytes:
    if value < 0:
        raise ValueError(f"a varint here is non-negative, got {value}")
    out = bytearray()
    while True:
        bits = value & 0x7F
        value >>= 7
        if value:
            out.append(bits | 0x80)
        else:
            out.append(bits)
            return bytes(out)


def _length_delimited(field: int, payload: bytes) -> bytes:
    return _varint(field << 3 | 2) + _varint(len(payload)) + payload


def encode_event(wall_time: float, step: int = 0, *, file_version: str | None = None,
                 scalars: dict[str, float] | None = None) -> bytes:
    """An ``Event`` message: ``wall_time`` (field 1, double, seconds since the epoch), ``step``
    (field 2, int64), ``file_version`` (field 3) or a ``Summary`` (field 5) of ``simple_value``
    scalars (``Summary.Value``: ``tag`` field 1, ``simple_value`` field 2, float)."""
    out = b"\x09" + struct.pack("<d", wall_time)
    if step:
        out += b"\x10" + _varint(step)
    if file_version is not None:
        out += _length_delimited(3, file_version.encode())
    if scalars:
        values = b"".join(
            _length_delimited(1, _length_delimited(1, tag.encode()) + b"\x15" + struct.pack("<f", value))
            for tag, value in scalars.items())
        out += _length_delimited(5, values)
    return out


def encode_record(data: bytes) -> bytes:
    """One TFRecord: length, its masked CRC, the data, the data's masked CRC."""
    length = struct.pack("<Q", len(data))
    return length + struct.pack("<I", masked_crc32c(length)) + data + struct.pack("<I", masked_crc32c(data))


class ScalarWriter:
    """Scalars into ``logdir/events.out.tfevents.<time>.<host>.<pid>`` (TensorBoard reads every
    file whose name holds ``tfevents``).
    Each ``add_scalars`` call is one event, flushed at once, so nothing logged is lost on a crash."""

    def __init__(self, logdir: Path | str):
        self.logdir = Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        now = time.time()
        self.path = self.logdir / f"events.out.tfevents.{int(now)}.{socket.gethostname()}.{os.getpid()}"
        self._file = open(self.path, "ab")
        self._write(encode_event(now, file_version="brain.Event:2"))

    def add_scalars(self, scalars: dict[str, float], step: int) -> None:
        self._write(encode_event(time.time(), step, scalars={k: float(v) for k, v in scalars.items()}))

    def _write(self, event: bytes) -> None:
        self._file.write(encode_record(event))
        self._file.flush()

    def close(self) -> None:
        self._file.close()


__all__ = ["ScalarWriter", "crc32c", "encode_event", "encode_record", "masked_crc32c"]
