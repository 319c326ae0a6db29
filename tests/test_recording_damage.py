"""Recordings from elsewhere are read defensively (``myod.interfaces.record.RecordingReader``): a
corrupt or truncated part is named with its offset (read up to it only with --partial), decompression
is bounded, malformed messages are skipped and counted; each against its control, the intact file."""

from __future__ import annotations

import json
import struct
import subprocess

import pytest

from conftest import MYOD, REPO
from myod.analysis.analyze import load
from myod.interfaces.record import Recorder, RecordingError, read_messages


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    subprocess.run(MYOD + ["run", "--backend", "sim", "--lockstep", "--no-zenoh", "--duration", "3", "--record",
                           str(path)], capture_output=True, timeout=300, cwd=REPO, check=True)
    return path


def states(path, partial=False) -> int:
    return sum(topic.endswith("/state") for topic, _, _ in read_messages(path, partial))


def damaged(recording, tmp_path, name: str, edit) -> str:
    data = bytearray(recording.read_bytes())
    edit(data)
    path = tmp_path / name
    path.write_bytes(bytes(data))
    return str(path)


def test_64_corrupt_bytes_are_named_with_their_offset_and_read_past_only_when_asked(recording, tmp_path):
    whole = states(recording)  # the control: the intact file, every cycle and the ramp
    assert whole >= 300
    middle = len(recording.read_bytes()) // 2
    path = damaged(recording, tmp_path, "corrupt.mcap", lambda d: d.__setitem__(slice(middle, middle + 64),
                                                                                 bytes(64)))
    with pytest.raises(RecordingError, match=r"corrupt or truncated at byte \d+.*--partial"):
        states(path)
    part = states(path, partial=True)
    assert 0 < part < whole
    analyze = subprocess.run(MYOD + ["analyze", path, "--out", str(tmp_path / "a")], capture_output=True,
                             text=True, timeout=300)
    assert analyze.returncode == 2 and "corrupt or truncated at byte" in analyze.stderr, analyze.stderr
    assert "Traceback" not in analyze.stderr
    partial = subprocess.run(MYOD + ["analyze", path, "--out", str(tmp_path / "b"), "--partial"],
                             capture_output=True, text=True, timeout=300)
    assert partial.returncode == 0 and "read up to there (--partial)" in partial.stderr, partial.stderr
    resume = subprocess.run(MYOD + ["run", "--resume", path, "--lockstep", "--duration", "1", "--no-zenoh"],
                            capture_output=True, text=True, timeout=300)
    assert resume.returncode == 2 and "corrupt or truncated at byte" in resume.stderr


def test_a_file_cut_in_the_middle_is_refused_unless_partial(recording, tmp_path):
    path = damaged(recording, tmp_path, "cut.mcap", lambda d: d.__delitem__(slice(len(d) * 2 // 3, None)))
    with pytest.raises(RecordingError, match="corrupt or truncated"):
        states(path)
    assert 0 < states(path, partial=True) < states(recording)


def test_a_chunk_that_declares_gigabytes_is_refused_without_decompressing(recording, tmp_path):
    def inflate(data: bytearray) -> None:
        at = data.index(b"\x06", 8 + 1 + 8)  # the first chunk record after magic and header (opcode 0x06)
        while True:  # a chunk's fields: opcode, length, start, end, uncompressed size, crc, compression
            length = struct.unpack_from("<Q", data, at + 1)[0]
            if length < len(data) and data[at + 1 + 8 + 16 + 8 + 4:at + 1 + 8 + 16 + 8 + 4 + 4] == b"\x04\x00\x00\x00":
                break
            at = data.index(b"\x06", at + 1)
        struct.pack_into("<Q", data, at + 1 + 8 + 16, 1 << 34)  # 16 GiB

    path = damaged(recording, tmp_path, "bomb.mcap", inflate)
    with pytest.raises(RecordingError, match=r"declares 17179869184 bytes uncompressed"):
        states(path)


def test_a_chunk_whose_crc_does_not_match_its_content_is_refused(recording, tmp_path):
    """The content decompresses, but not to what was written: only the CRC tells."""
    def wrong_crc(data: bytearray) -> None:
        at = data.index(b"\x04\x00\x00\x00zstd") - 4  # a chunk's uncompressed CRC precedes its compression
        struct.pack_into("<I", data, at, struct.unpack_from("<I", data, at)[0] ^ 0x5A5A5A5A)

    path = damaged(recording, tmp_path, "crc.mcap", wrong_crc)
    with pytest.raises(RecordingError, match="CRC"):
        states(path)


def test_malformed_messages_and_a_config_bomb_are_skipped_and_counted(recording, tmp_path, caplog):
    good = [m for topic, _, m in read_messages(recording) if topic.endswith("/state")][:50]
    bomb = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n" for p, c in zip("abcdefgh", "bcdefghi"))
    path = tmp_path / "hostile.mcap"
    recorder = Recorder(path, "arm", bomb)
    for i, message in enumerate(good):
        recorder.write("state", "myod.state/1", json.dumps(message), message["time"])
        if i % 10 == 0:
            recorder.write("state", "myod.state/1", "not json at all", message["time"])
            recorder.write("state", "myod.state/1", json.dumps([1, 2, 3]), message["time"])
            recorder.write("state", "myod.state/1", json.dumps(dict(message, x=[1.0])), message["time"])
            recorder.write("state", "myod.state/1", json.dumps(dict(message, time="soon")), message["time"])
    recorder.close()
    rec = load(path)
    assert len(rec.t) == len(good) and rec.config == {}
    text = caplog.text
    assert "skipped 10 malformed message" in text and "skipped 10 malformed message(s)" in text
    assert "config attachment is not used" in text
