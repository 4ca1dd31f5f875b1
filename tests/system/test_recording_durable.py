"""Durable recording: a signalled ``optctl run --record`` leaves a readable bag.

SIGINT and SIGTERM close the bag cleanly (exit status 130, as for Ctrl-C); after SIGKILL the
complete chunks on disk are recovered by ``optctl bag repair``. The simulator is
deterministic, so a short clean run of the same world is the reference the signalled bags
must be a prefix of (the ``*/status`` topics carry wall-clock solve times and are compared
by topic and stamp only).
"""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from optctl.app.cli import main as cli
from optctl.core import messages as m
from optctl.core.bus import Bus
from robot_io.bag_repair import repair_bag, scan_mcap
from robot_io.recording import FLUSH_S, BagRecorder, bag_summary, read_bag

# the IGVC course takes ~70 simulated seconds: the run cannot finish before the signal
RUN = [sys.executable, "-m", "optctl", "run", "--world", "igvc", "--quiet"]
SIGNAL_AFTER_S = 1.5  # of recorded (simulated) time on disk


def _mcap(bag: Path) -> Path:
    return bag / f"{bag.name}.mcap"


def _disk_end_s(file: Path) -> float:
    """Latest message stamp in the complete chunks on disk (chunk headers only: cheap)."""
    try:
        data = file.open("rb")
    except FileNotFoundError:
        return -1.0
    end = -1.0
    with data:
        size = file.stat().st_size
        position = 8
        while position + 9 <= size:
            data.seek(position)
            opcode, length = struct.unpack("<BQ", data.read(9))
            if position + 9 + length > size:
                break
            if opcode == 0x06:  # Chunk: start time, end time, ...
                end = max(end, struct.unpack("<QQ", data.read(16))[1] * 1e-9)
            position += 9 + length
    return end


def _messages(file: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) in file order, by the plain ``mcap`` reader."""
    from mcap.reader import make_reader

    with file.open("rb") as stream:
        reader = make_reader(stream)
        return [(channel.topic, message.log_time, bytes(message.data))
                for _, channel, message in reader.iter_messages(log_time_order=False)]


def _rosbags_count(bag: Path) -> tuple[int, int]:
    """(messages the rosbags reader yields, messages its metadata says)."""
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        return sum(1 for _ in reader.messages()), reader.message_count


def _same_prefix(got: list, reference: list) -> int:
    """Number compared; asserts ``got`` is the reference's first messages in order."""
    n = min(len(got), len(reference))
    for i in range(n):
        topic, stamp, data = got[i]
        assert (topic, stamp) == reference[i][:2], f"message {i} differs"
        if not topic.endswith("/status"):
            assert data == reference[i][2], f"message {i} ({topic}) bytes differ"
    return n


def _start(bag: Path) -> subprocess.Popen:
    return subprocess.Popen([*RUN, "--duration", "60", "--record", str(bag)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for_data(process: subprocess.Popen, bag: Path) -> list[tuple[float, float]]:
    """Poll until SIGNAL_AFTER_S of messages are on disk; (wall, on-disk end) samples."""
    samples = []
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        assert process.poll() is None, process.stderr.read().decode()
        samples.append((time.monotonic(), _disk_end_s(_mcap(bag))))
        if samples[-1][1] >= SIGNAL_AFTER_S:
            return samples
        time.sleep(0.05)
    process.kill()
    pytest.fail("no recorded data on disk in 90 s")


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> list[tuple[str, int, bytes]]:
    """Every message of a clean 5 s run of the same world and seed."""
    bag = tmp_path_factory.mktemp("ref") / "ref"
    done = subprocess.run([*RUN, "--duration", "5", "--record", str(bag)],
                          capture_output=True, timeout=120)
    # 5 s reach no goal of the course: status 3 (timeout), the bag closed cleanly all the same
    assert done.returncode == 3, done.stderr.decode()
    return _messages(_mcap(bag))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_closes_bag_cleanly(tmp_path, reference, signum):
    bag = tmp_path / "run"
    process = _start(bag)
    samples = _wait_for_data(process, bag)
    process.send_signal(signum)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr.decode()
    assert b"Traceback" not in stderr and b"interrupted" in stderr
    # what the run did until then, as a finished run reports it
    assert b"optctl run: interrupted at t=" in stdout and b"result                interrupted" \
        in stdout
    got = _messages(_mcap(bag))  # the indexed reader: summary and footer were written
    read, declared = _rosbags_count(bag)
    assert read == declared == len(got) == bag_summary(bag)["messages"]
    assert max(stamp for _, stamp, _ in got) * 1e-9 >= samples[-1][1]  # nothing on disk lost
    _same_prefix(got, reference)


def test_sigkill_bag_is_repaired(tmp_path, reference, capsys):
    bag = tmp_path / "run"
    process = _start(bag)
    samples = _wait_for_data(process, bag)
    trigger_wall, trigger_s = samples[-1]
    first_wall, first_s = next((w, s) for w, s in samples if s >= 0)
    rate = (trigger_s - first_s) / max(trigger_wall - first_wall, 1e-3)  # sim s per wall s
    time.sleep(0.7)
    kill_wall = time.monotonic()
    process.send_signal(signal.SIGKILL)
    process.communicate(timeout=30)
    assert process.returncode == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()  # rosbags writes it at close only

    assert cli(["bag", "info", str(bag), "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["complete"] is False and info["messages"] > 0
    out = tmp_path / "repaired"
    assert cli(["bag", "repair", str(bag), "--out", str(out), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["written"] == figures["messages"] == info["messages"]

    got = _messages(_mcap(out))
    read, declared = _rosbags_count(out)
    assert read == declared == len(got) == figures["written"]
    assert sum(1 for _ in read_bag(out)) == len(got)  # every message decodes
    assert _same_prefix(got, reference) == min(len(got), len(reference))
    recovered_end_s = max(stamp for _, stamp, _ in got) * 1e-9
    killed_at_s = trigger_s + rate * (kill_wall - trigger_wall)  # estimated sim time at kill
    assert recovered_end_s >= killed_at_s - 2.0, (recovered_end_s, killed_at_s)


# ------------------------------------------------------------------ in-process, no signals


def _odometry(i: int) -> m.RawOdometry:
    return m.RawOdometry(0.01 * i, 0.001 * i, 0.002 * i, 0.1, 0.2, 0.0)


def test_recorder_flushes_chunks_while_recording(tmp_path):
    """Between two messages the file on disk already holds all but the last FLUSH_S."""
    bag = tmp_path / "live"
    recorder = BagRecorder(bag).attach(bus := Bus())
    lags = []
    for i in range(400):  # 4 s at 100 Hz, far less than rosbags' 1 MiB chunk
        bus.publish("odom_raw", _odometry(i))
        if i % 50 == 49 and i > 50:  # the first chunk closes at 0.5 s
            lags.append(0.01 * i - scan_mcap(bag).summary()["end_s"])
    recorder.close()
    assert max(lags) <= FLUSH_S + 1e-9
    assert bag_summary(bag)["messages"] == 400


def test_repair_of_truncated_file_keeps_complete_chunks(tmp_path):
    bag = tmp_path / "whole"
    with BagRecorder(bag) as recorder:
        for i in range(300):
            recorder.write("odom_raw", _odometry(i))
            recorder.write("sonar_pings", m.SonarPings(0.01 * i, np.full(8, 1.5), 0.1, 5.0))
    whole = _messages(_mcap(bag))
    data = _mcap(bag).read_bytes()
    previous = -1
    for fraction in (0.2, 0.45, 0.7, 0.95):
        cut = tmp_path / f"cut{fraction}"
        cut.mkdir()
        (cut / "cut.mcap").write_bytes(data[:int(fraction * len(data))])
        out = tmp_path / f"fixed{fraction}"
        figures = repair_bag(cut / "cut.mcap", out)
        got = _messages(out / f"{out.name}.mcap")
        assert got == whole[:len(got)]  # the first N, in order, byte for byte
        assert figures["written"] == len(got) > previous
        assert _rosbags_count(out)[0] == len(got)
        previous = len(got)
    assert previous >= 0.8 * len(whole)  # 95 % of the file: only the cut chunk is lost


def test_interrupt_during_a_write_waits_for_its_end():
    from robot_io import recording

    finished = []
    with pytest.raises(KeyboardInterrupt), recording._SignalsHeld():  # as a write holds
        recording.interrupt_handler(signal.SIGTERM, None)  # arrives mid-write
        finished.append("write")
    assert finished == ["write"]
    with pytest.raises(KeyboardInterrupt):  # between writes: at once
        recording.interrupt_handler(signal.SIGINT, None)
