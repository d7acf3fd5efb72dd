"""Hostile MCAP files for the tests of issue 23 (made with the ``mcap`` library's own records):
chunks whose declared or produced size is a bomb, names that climb out of a directory. Their channel
is the graph's K(t), ``StiffnessStamped`` (the bulk of a session's bag), with its installed schema and
real CDR messages (made by mcap-ros2-support's encoder from that schema, not by the project's code)."""
from __future__ import annotations

import struct
from pathlib import Path

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Schema
from mcap_ros2._dynamic import serialize_dynamic

from rehab_bag import mcap_bag

MAGIC = b"\x89MCAP0\r\n"
TYPE = "rehab_interfaces/msg/StiffnessStamped"
SCHEMA_TEXT = mcap_bag.message_definition(TYPE)[1].encode()
#: one K(t) message's CDR: stamp 1 s, K = I (N·m/rad)
STIFFNESS_CDR = bytes(serialize_dynamic(TYPE, SCHEMA_TEXT.decode())[TYPE](
    {"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": ""}, "k": [1.0, 0.0, 0.0, 1.0]}))


def records_bytes(*records) -> bytes:
    b = RecordBuilder()
    for r in records:
        r.write(b)
    return b.end()


def mcap_file(path, *records) -> Path:
    """``path``: magic, a ros2 Header, ``records`` (bytes or records), DataEnd, an empty Footer, magic."""
    body = b"".join(r if isinstance(r, (bytes, bytearray)) else records_bytes(r) for r in records)
    data = (MAGIC + records_bytes(Header(profile="ros2", library="hostile")) + body
            + records_bytes(DataEnd(data_section_crc=0), Footer(summary_start=0, summary_offset_start=0,
                                                                  summary_crc=0)) + MAGIC)
    path = Path(path)
    path.write_bytes(data)
    return path


def chunk(inner: bytes, *, compression: str = "zstd", declared: int | None = None,
          content_size: int | None = None) -> Chunk:
    """A Chunk of the records ``inner``; ``declared``: its uncompressed_size (default: the truth);
    ``content_size``: the size the zstd frame itself claims (default: none written)."""
    if compression == "zstd":
        if content_size is None:
            data = zstandard.ZstdCompressor(level=19, write_content_size=False).compress(inner)
        else:
            data = zstd_claiming(inner, content_size)
    elif compression == "lz4":
        import lz4.frame
        data = lz4.frame.compress(inner, compression_level=16)
    else:
        data = inner
    return Chunk(compression=compression, data=data, message_start_time=0, message_end_time=0,
                 uncompressed_crc=0, uncompressed_size=len(inner) if declared is None else declared)


def zstd_claiming(inner: bytes, content_size: int) -> bytes:
    """A zstd frame of ``inner`` whose header claims ``content_size`` bytes (its Frame_Content_Size
    field rewritten: single segment, 8 bytes; RFC 8878 3.1.1.1)."""
    frame = zstandard.ZstdCompressor(write_content_size=True, write_checksum=False).compress(inner)
    fhd = frame[4]
    fcs_bytes = {0: 1 if fhd & 0x20 else 0, 1: 2, 2: 4, 3: 8}[fhd >> 6]
    did_bytes = {0: 0, 1: 1, 2: 2, 3: 4}[fhd & 3]
    blocks = frame[4 + 1 + (0 if fhd & 0x20 else 1) + did_bytes + fcs_bytes:]
    return frame[:4] + bytes([0xE0]) + struct.pack("<Q", content_size) + blocks


def zeros_zstd(n: int) -> bytes:
    """A zstd frame of ``n`` zero bytes, made piecewise (never ``n`` bytes in memory)."""
    c = zstandard.ZstdCompressor(level=19, write_content_size=False).compressobj()
    piece = bytes(1 << 20)
    out = [c.compress(piece) for _ in range(n >> 20)]
    return b"".join(out) + c.compress(bytes(n & ((1 << 20) - 1))) + c.flush()


def zero_chunk(n: int) -> Chunk:
    """A chunk whose zstd data decompresses to ``n`` zero bytes (as many 9-byte empty records of opcode 0)."""
    return Chunk(compression="zstd", data=zeros_zstd(n), message_start_time=0, message_end_time=0,
                 uncompressed_crc=0, uncompressed_size=n)


def schema_channel(topic: str = "/stiffness", cid: int = 1) -> tuple:
    return (Schema(id=1, name=TYPE, encoding="ros2msg", data=SCHEMA_TEXT),
            Channel(id=cid, topic=topic, message_encoding="cdr", schema_id=1, metadata={}))


#: the byte offset of the first record after :func:`schema_channel`'s (where a test's first chunk starts)
FIRST_CHUNK_AT = len(MAGIC) + len(records_bytes(Header(profile="ros2", library="hostile"), *schema_channel()))


def message(cid: int = 1, t: int = 0, data: bytes = STIFFNESS_CDR) -> Message:
    return Message(channel_id=cid, sequence=0, log_time=t, publish_time=t, data=data)
