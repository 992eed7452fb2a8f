"""The TensorBoard event writer: CRC-32C against RFC 3720's vectors, an event's bytes derived by
hand from the protocol-buffer wire format, and the file read back by tensorboardX's own protos
and CRC where tensorboardX is installed."""

from __future__ import annotations

import struct

import pytest

from ldc_jax.train import tensorboard
from ldc_jax.train.loop import Logger


def test_crc32c_matches_rfc3720_vectors():
    assert tensorboard.crc32c(b"123456789") == 0xE3069283
    assert tensorboard.crc32c(bytes(32)) == 0x8A9136AA
    assert tensorboard.crc32c(b"\xff" * 32) == 0x62A8AB43
    assert tensorboard.crc32c(bytes(range(32))) == 0x46DD794E


def test_scalar_event_bytes_by_hand():
    got = tensorboard.encode_event(1.0, 3, scalars={"loss": 0.5})
    # wall_time: tag 0x09, double 1.0; step: tag 0x10, varint 3; summary: tag 0x2a, length 13,
    # holding one Value (tag 0x0a, length 11): tag string (0x0a, 4, "loss"), simple_value (0x15, float 0.5).
    want = bytes.fromhex("09 000000000000f03f 10 03 2a 0d 0a 0b 0a 04") + b"loss" + bytes.fromhex("15 0000003f")
    assert got == want
    # A step of 300 takes two varint bytes: 300 = 0b10_0101100 -> 0xac 0x02.
    assert tensorboard.encode_event(0.0, 300)[9:] == bytes.fromhex("10 ac 02")


def test_record_framing():
    data = b"abc"
    record = tensorboard.encode_record(data)
    assert record[:8] == struct.pack("<Q", 3) and record[12:15] == data and len(record) == 19
    crc = tensorboard.crc32c(data)
    rotated = ((crc >> 15) | (crc << 17)) & 0xFFFFFFFF
    assert struct.unpack("<I", record[15:])[0] == (rotated + 0xA282EAD8) & 0xFFFFFFFF


def _records(path):
    blob, records = path.read_bytes(), []
    while blob:
        (length,) = struct.unpack("<Q", blob[:8])
        records.append((blob[:8], struct.unpack("<I", blob[8:12])[0], blob[12:12 + length],
                        struct.unpack("<I", blob[12 + length:16 + length])[0]))
        blob = blob[16 + length:]
    return records


def test_logger_events_read_back_by_tensorboardx(tmp_path):
    pytest.importorskip("tensorboardX")
    from tensorboardX.proto.event_pb2 import Event
    from tensorboardX.record_writer import masked_crc32c

    log = Logger(tmp_path)
    log.write({"step": 1, "loss": 2.5, "lr": 1e-3})
    log.write({"step": 2, "loss": 1.25, "lr": 5e-4})
    log.close()
    (path,) = (tmp_path / "tb").glob("events.out.tfevents.*")
    events = []
    for length, length_crc, data, data_crc in _records(path):
        assert masked_crc32c(length) == length_crc and masked_crc32c(data) == data_crc
        event = Event()
        event.ParseFromString(data)
        events.append(event)
    assert events[0].file_version == "brain.Event:2"
    got = {(e.step, v.tag): v.simple_value for e in events[1:] for v in e.summary.value}
    assert got == {(1, "train/loss"): 2.5, (1, "train/lr"): pytest.approx(1e-3),
                   (2, "train/loss"): 1.25, (2, "train/lr"): pytest.approx(5e-4)}
    assert all(e.wall_time > 1.6e9 for e in events)


def test_negative_varint_is_refused():
    with pytest.raises(ValueError, match="non-negative"):
        tensorboard.encode_event(0.0, -1)
