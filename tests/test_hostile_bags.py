"""Hostile files (issue 23): MCAP chunks whose declared or produced size is a bomb, the replay
patient's recording that is not a table. Each refused in one line naming the file or the chunk (its
offset, the bound), within bounded memory: the traced peak (tracemalloc) is the figure. No DDS."""
from __future__ import annotations

import os
import tracemalloc

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from aan_core import replay, scenario
from rehab_bag import bagtool, mcap_bag

import hostile_bags as H

pytestmark = pytest.mark.unit

BOUND = getattr(mcap_bag, "MAX_CHUNK_BYTES", 16 * 2 ** 20)    # (getattr: the file also runs on the code before)
MiB = 2 ** 20


def traced(fn, *a):
    """``(fn(*a), peak bytes traced)``."""
    tracemalloc.start()
    try:
        return fn(*a), tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def info(path, capsys):
    code = bagtool.main(["info", str(path)])
    out, err = capsys.readouterr()
    return code, out, err


def bag_with(tmp_path, name, *chunks, topic="/stiffness"):
    return H.mcap_file(tmp_path / name, *H.schema_channel(topic), *chunks)


MESSAGES = H.records_bytes(*(H.message(t=k) for k in range(3)))


@pytest.mark.parametrize("kind", ["zstd declares 2 GiB", "zstd frame claims 2 GiB", "lz4 declares 2 GiB"])
def test_a_chunk_declaring_gigabytes_is_refused_unread(tmp_path, capsys, kind):
    """Before: the mcap library's breakup_chunk handed the declared size to zstandard, which allocated
    it (2048 MiB traced for a 321-byte file); lz4 ignored it. Now: one line, the chunk, its offset, the bound."""
    c = {"zstd declares 2 GiB": lambda: H.chunk(MESSAGES, declared=2 ** 31, content_size=2 ** 31),
         "zstd frame claims 2 GiB": lambda: H.chunk(MESSAGES, content_size=2 ** 31),
         "lz4 declares 2 GiB": lambda: H.chunk(MESSAGES, compression="lz4", declared=2 ** 31)}[kind]()
    path = bag_with(tmp_path, "bomb.mcap", c)
    (code, out, err), peak = traced(info, path, capsys)
    assert peak < 16 * MiB, f"{peak / MiB:.0f} MiB traced"
    assert code == 0 and "Traceback" not in err and "Messages:          0" in out
    refused = [line for line in out.splitlines() if line.startswith("Refused:")]
    assert len(refused) == 1 and f"chunk at byte {H.FIRST_CHUNK_AT}" in refused[0], out
    if "declares" in kind:
        assert f"declares {2 ** 31} bytes" in refused[0] and f"bound of {BOUND} bytes" in refused[0]
    else:   # zstd itself refuses the frame's window before allocating it
        assert "does not decompress" in refused[0]


def test_a_few_kilobytes_decompressing_to_200_mb_are_refused_by_their_declared_size(tmp_path, capsys):
    """The red team's CPU bomb: 6.7 KB of zstd, 200 MB of zeros = 22 million empty records, each parsed
    by breakup_chunk (12.8 s of CPU, 287 MB peak RSS, measured with /usr/bin/time). Now: refused unread."""
    path = bag_with(tmp_path, "zeros.mcap", H.zero_chunk(200 * MiB))
    assert path.stat().st_size < 8000
    (code, out, _), peak = traced(info, path, capsys)
    assert code == 0 and peak < 16 * MiB and f"declares {200 * MiB} bytes" in out


def test_a_chunk_producing_more_than_it_declares_is_stopped_at_its_declared_size(tmp_path):
    """Declares 100 bytes, its zstd data makes 50 MB (lz4: 1000 bytes and 50 MB): the streamed
    decompression stops at 101 bytes; an honest chunk of zeros under the bound is refused at its first
    record (opcode 0 is no record a chunk holds), not parsed 9 bytes at a time."""
    z = H.zero_chunk(50 * MiB)
    z.uncompressed_size = 100
    import lz4.frame
    lz = H.chunk(b"", compression="lz4")
    lz.data, lz.uncompressed_size = lz4.frame.compress(bytes(50 * MiB)), 1000
    for name, c, said in (("zlie", z, "produces more than the 100 bytes it declares"),
                          ("llie", lz, "produces more than the 1000 bytes it declares"),
                          ("z10", H.zero_chunk(10 * MiB), "a record of opcode 0x00")):
        path = bag_with(tmp_path, f"{name}.mcap", c)
        rep = mcap_bag.RecoverReport(source=path)
        got, peak = traced(lambda: list(mcap_bag.scan_complete_records(path, rep)))
        assert said in rep.refused and f"chunk at byte {H.FIRST_CHUNK_AT}" in rep.refused, rep.refused
        assert peak < (12 if name == "z10" else 4) * MiB, (name, peak)
        assert [type(r).__name__ for r in got] == ["Header", "Schema", "Channel"]


def test_small_chunks_cannot_add_up_past_the_files_budget(tmp_path, monkeypatch):
    """Many chunks, each honest and under the bound: all of a file's chunks together may yield at most
    MAX_EXPANSION times its size (or one bound); the chunk that would pass it is refused."""
    monkeypatch.setattr(mcap_bag, "MAX_CHUNK_BYTES", 64 * 1024)
    monkeypatch.setattr(mcap_bag, "MAX_EXPANSION", 1)      # this file compresses 16x: 1x makes it bite
    inner = H.records_bytes(*(H.message(t=k) for k in range(500)))        # 500 K(t) messages, 52 bytes of CDR each
    path = bag_with(tmp_path, "many.mcap", *(H.chunk(inner) for _ in range(20)))
    budget = mcap_bag.chunk_budget(path.stat().st_size)
    assert budget == 64 * 1024 < 20 * len(inner)
    rep = mcap_bag.RecoverReport(source=path)
    msgs = [r for r in mcap_bag.scan_complete_records(path, rep) if type(r).__name__ == "Message"]
    assert len(msgs) == 500 * (budget // len(inner)) and rep.chunks == budget // len(inner)
    assert f"bound of {budget - rep.chunks * len(inner)} bytes" in rep.refused


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@example(k=1, compression="lz4", declared=0)        # CI found it: an lz4 chunk declaring 0 bytes was read as empty
@given(k=st.integers(0, 40), compression=st.sampled_from(["zstd", "lz4", ""]),
       declared=st.one_of(st.none(), st.integers(0, 2 ** 63 - 1), st.integers(0, 4096)))
def test_size_bombs_are_refused_exactly_when_they_lie_or_pass_the_bound(tmp_path, monkeypatch, k, compression,
                                                                        declared):
    """Hypothesis: a chunk of ``k`` messages that declares ``declared`` bytes (None: the truth) under a
    bound of 2 KiB is read whole iff it declares its true size within the bound; otherwise refused in
    one line naming it, nothing of it read."""
    monkeypatch.setattr(mcap_bag, "MAX_CHUNK_BYTES", 2048)
    inner = H.records_bytes(*(H.message(t=j) for j in range(k)))
    c = H.chunk(inner, compression=compression or "none", declared=declared)
    c.compression = compression
    path = bag_with(tmp_path, "h.mcap", c)
    rep = mcap_bag.RecoverReport(source=path)
    got = [r for r in mcap_bag.scan_complete_records(path, rep) if type(r).__name__ == "Message"]
    truth = len(inner)
    if (declared is None or declared == truth) and truth <= 2048:
        assert len(got) == k and rep.complete and not rep.refused
    else:
        assert got == [] and rep.refused.startswith(f"chunk at byte {H.FIRST_CHUNK_AT}") and "\n" not in rep.refused
        if declared is not None and declared > 2048:
            assert f"declares {declared} bytes uncompressed, more than the bound of 2048 bytes" in rep.refused


def test_the_bag_check_reads_the_summary_within_bounds(tmp_path):
    """check.bag_counts reads a summary itself: the mcap reader's get_summary decompresses whole any
    chunk a summary section holds (a footer may point anywhere)."""
    from mcap.records import Footer
    from rehab_bag import check
    c = H.chunk(MESSAGES, declared=2 ** 31, content_size=2 ** 31)
    body = H.records_bytes(*H.schema_channel())
    start = len(H.MAGIC) + len(H.records_bytes(__import__("mcap.records", fromlist=["Header"]).Header(
        profile="ros2", library="hostile"))) + len(body)
    data = (H.MAGIC + H.records_bytes(__import__("mcap.records", fromlist=["Header"]).Header(profile="ros2",
                                                                                            library="hostile"))
            + body + H.records_bytes(c, Footer(summary_start=start, summary_offset_start=0, summary_crc=0)) + H.MAGIC)
    path = tmp_path / "summary-bomb.mcap"
    path.write_bytes(data)
    with pytest.raises(check.BagCheckError, match="has no summary"), _peak_below(16 * MiB):
        check.bag_counts(str(path))


class _peak_below:
    def __init__(self, limit):
        self.limit = limit

    def __enter__(self):
        tracemalloc.start()

    def __exit__(self, *exc):
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < self.limit, f"{peak / MiB:.0f} MiB traced"
        return False


# ------------------------------------------------------------------------------------------------
# the replay patient's recording
# ------------------------------------------------------------------------------------------------

def _replay(path):
    return scenario.load("paper-3.1a", {"patient.profile": "replay", "patient.replay.file": str(path)})


def test_the_replay_reader_refuses_what_is_not_a_table_in_one_line(tmp_path):
    """Before: /dev/zero raised mcap's InvalidMagic (a traceback through the scenario), a binary .csv a
    UnicodeDecodeError, a 300 MB file was read whole, a FIFO blocked. Now one line naming the file."""
    binary = tmp_path / "random.csv"
    binary.write_bytes(os.urandom(4096) + b"\0")
    huge = tmp_path / "huge.csv"
    with open(huge, "wb") as f:          # sparse: 300 MB that are never read
        f.truncate(300 * MiB)
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    nul = tmp_path / "nul.csv"
    nul.write_bytes(b"time_s,tau1,tau2\n0,1,2\n\0\0\0")
    bomb = bag_with(tmp_path, "bomb.mcap", H.chunk(MESSAGES, declared=2 ** 31, content_size=2 ** 31))
    cases = [("/dev/zero", "is a device, FIFO or socket"), (str(fifo), "is a device, FIFO or socket"),
             (str(tmp_path), "is a directory"), (str(binary), "is a binary file, not a table"),
             (str(nul), "is a binary file, not a table"),
             (str(huge), f"holds {300 * MiB} bytes, more than the bound of {replay.MAX_TABLE_BYTES} bytes"),
             (str(bomb), f"chunk at byte {H.FIRST_CHUNK_AT} declares 2147483648 bytes uncompressed, more than the bound"),
             (str(tmp_path / "junk.mcap"), "is not an MCAP file")]
    (tmp_path / "junk.mcap").write_bytes(os.urandom(2000))
    for path, said in cases:
        with _peak_below(16 * MiB), pytest.raises(scenario.ScenarioError) as e:
            _replay(path)
        msg = str(e.value)
        assert said in msg and path in msg and "\n" not in msg, (path, msg)


def test_a_text_table_that_is_not_utf8_or_has_short_rows_is_named(tmp_path):
    latin = tmp_path / "latin.csv"
    latin.write_bytes("time_s,tau1,tau2\n0,1,2\n# caf\xe9\n".encode("latin-1"))
    short = tmp_path / "short.csv"
    short.write_text("time_s,tau1,tau2\n0,1,2\n0.001,1\n")
    for path, said in ((latin, "is not a text table (not UTF-8"), (short, "row 3")):
        with pytest.raises(scenario.ScenarioError, match=f"{path}.*" + said.replace("(", r"\(")):
            _replay(path)


def test_the_bounded_mcap_reader_gives_the_recording_the_mcap_library_gives(tmp_path):
    """A bag of a patient's torque read by the bounded reader holds what make_reader's
    iter_decoded_messages gives (zstd, lz4 and plain chunks, several of them)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from helpers import cdr, type_name
    from rehab_runtime import msgs, topics
    for comp in ("zstd", "lz4", "none"):
        path = tmp_path / f"tau-{comp}.mcap"
        with mcap_bag.BagWriter(path, compression=comp, chunk_size=2000) as w:
            for n in range(300):
                m = msgs.joint_state(msgs.stamp_of(n * 1_000_000), ("j1", "j2"), effort=(0.01 * n, -0.5))
                if not w.has_topic("/patient/joint_torque"):
                    w.add_topic("/patient/joint_torque", type_name(m), offered_qos_profiles=[topics.GRAPH_QOS])
                w.write("/patient/joint_torque", cdr(m), n)
        rec = replay._from_mcap(str(path), "patient/joint_torque")
        with open(path, "rb") as f:
            ref = [(m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec, tuple(m.effort)) for *_, m in
                   make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
        assert [(int(t), tuple(x)) for t, x in zip(rec.t_ns, rec.tau)] == ref and len(ref) == 300


def test_bag_view_refuses_a_bomb_before_the_mcap_reader_sees_it(tmp_path, capsys):
    """``bag view`` plays through the bounded reader (live_view.play_bag reads with
    mcap_bag.scan_complete_records), so the chunk is refused unread, in one line, before any server starts."""
    path = bag_with(tmp_path, "bomb.mcap", H.chunk(MESSAGES, declared=2 ** 31, content_size=2 ** 31))
    code = bagtool.main(["view", str(path), "--port", "0"])
    _, err = capsys.readouterr()
    assert code == 1 and err.count("\n") == 1 and f"chunk at byte {H.FIRST_CHUNK_AT} declares 2147483648 bytes" in err, err
