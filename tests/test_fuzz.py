"""A fuzz harness: hostile datagrams at every port of both processes during a lockstep flight.

Seeded (the seed is printed, so a failure replays): random bytes, truncated and oversized frames, MAVLink 1
frames, and frames with a valid checksum and a random payload for every message id of the dialect (so
NaN, Inf, huge and negative fields).  The flight must not notice: no exception, the clean run's IAE to
the last digit, wall-clock stalls under 50 ms (99.9 % of the periods; the attacker runs on the same two cores).
"""
from __future__ import annotations

import json
import os
import pathlib
import random
import socket
import subprocess
import sys
import threading

import pytest
import yaml

from mavlink_defs import dialect
from mavlink_defs.connection import free_udp_port
from mavlink_defs.gate import InboundGate
from mavlink_defs.tlog import read_tlog

SEED = int(os.environ.get("ADRC_SITL_FUZZ_SEED", "20261215"))


def hostile_datagrams(rng: random.Random, n: int):
    """``n`` datagrams of the kinds in the module docstring, drawn from ``rng``."""
    mod = dialect.load()
    classes = sorted(mod.mavlink_map.values(), key=lambda c: c.id)
    seq = 0
    for _ in range(n):
        kind = rng.random()
        seq = (seq + 1) & 0xFF
        if kind < 0.15:                                   # random bytes
            yield rng.randbytes(rng.randint(1, 300))
            continue
        cls = rng.choice(classes)
        size = cls.unpacker.size
        payload = rng.randbytes(size)
        if kind < 0.25:                                   # MAVLink 1 (ids < 256 only)
            if cls.id > 255:
                yield rng.randbytes(rng.randint(1, 40))
                continue
            body = bytes((size & 0xFF, seq, rng.randint(0, 255), rng.randint(0, 255), cls.id)) + payload[:255]
            crc = dialect.mcrf4xx(body + bytes((cls.crc_extra,)))
            yield bytes((0xFE,)) + body + crc.to_bytes(2, "little")
            continue
        head = bytes((len(payload) & 0xFF, 0, 0, seq, rng.randint(0, 255), rng.randint(0, 255),
                      cls.id & 0xFF, (cls.id >> 8) & 0xFF, (cls.id >> 16) & 0xFF))
        crc = dialect.mcrf4xx(head + payload + bytes((cls.crc_extra,)))
        frame = bytes((0xFD,)) + head + payload + crc.to_bytes(2, "little")
        if kind < 0.35:
            yield frame[:rng.randint(1, len(frame) - 1)]   # truncated
        elif kind < 0.40:
            yield frame * rng.randint(50, 200)            # oversized (up to ~60 kB)
        elif kind < 0.45:
            yield frame[:3] + bytes((frame[3] | 0x80,)) + frame[4:]   # unknown incompatibility flag
        else:
            yield frame                                   # valid checksum, random payload


def test_the_gate_survives_every_kind_and_counts_it():
    gate = InboundGate(1, 1)
    rng = random.Random(SEED)
    accepted = 0
    for data in hostile_datagrams(rng, 20000):
        accepted += len(gate.feed(data, ("127.0.0.1", 9)))
    counts = dict(gate.rejected)
    print(f"fuzz seed {SEED}: accepted {accepted}, rejected {counts}")
    for reason in ("garbage", "truncated", "bad_flags", "other_target", "non_finite"):
        assert counts.get(reason, 0) > 0, (reason, counts)


def _mission(tmp_path):
    p = tmp_path / "hold.yaml"
    p.write_text(yaml.safe_dump({"name": "hold", "profile": "paper", "limits": None,
                                 "segments": [{"type": "step", "duration": 60.0, "position": [0.2, 0.0, 0.2],
                                               "accept": {"settle_error": 1.0, "tilt_pp": 3.0, "max_tilt": 3.0}}]}))
    return p


def _launch(tmp_path, name, attack=None):
    argv = [sys.executable, "-m", "companion.cli", "launch", "--json", "--no-plots", "--out", str(tmp_path / name),
            "--gcs-url", f"udpout:127.0.0.1:{free_udp_port()}", "--mission", str(_mission(tmp_path))]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list = []
    started = threading.Event()

    def read_err():
        for line in p.stderr:
            lines.append(line)
            if "mission starts" in line and attack is not None and not started.is_set():
                started.set()
                threading.Thread(target=attack, args=(p.pid,), daemon=True).start()

    t = threading.Thread(target=read_err, daemon=True)
    t.start()
    try:
        out = p.stdout.read()
        p.wait(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    t.join(5)
    assert p.returncode == 0, "".join(lines)[-3000:]
    return json.loads(out)


def _ports(launch_pid: int) -> list:
    """Every UDP port of the run's two processes (the vehicle's two links, the companion's)."""
    ports = []
    for pid in open(f"/proc/{launch_pid}/task/{launch_pid}/children").read().split():
        inodes = set()
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
        for line in open("/proc/net/udp").read().splitlines()[1:]:
            cols = line.split()
            if cols[9] in inodes:
                ports.append(int(cols[1].split(":")[1], 16))
    return ports


@pytest.mark.slow
def test_100k_hostile_frames_per_port_during_a_lockstep_flight_change_nothing(tmp_path):
    print(f"fuzz seed {SEED} (ADRC_SITL_FUZZ_SEED replays it)")
    clean = _launch(tmp_path, "clean")
    report = {}

    def attack(launch_pid):
        try:
            ports = _ports(launch_pid)
            report["ports"] = ports
            rng = random.Random(SEED)
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            n = 0
            try:
                for data in hostile_datagrams(rng, 100_000):
                    for port in ports:
                        try:
                            s.sendto(data, ("127.0.0.1", port))
                        except OSError:
                            pass
                    n += 1
            finally:
                s.close()
            report["sent"] = n
        except BaseException as exc:      # reported by the assertion below
            report["error"] = repr(exc)

    fuzzed = _launch(tmp_path, "fuzzed", attack)
    # All of it while the vehicle flew (the attack ends before the run does).
    assert report.get("sent") == 100_000 and len(report["ports"]) == 3, report
    assert fuzzed["completed"] and fuzzed["iae"] == clean["iae"], (fuzzed["iae"], clean["iae"])
    stamps = [t for t, m in read_tlog(pathlib.Path(fuzzed["run_dir"]) / "companion.tlog")
              if m.get_type() == "ODOMETRY"]
    gaps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
    # us of wall clock between two states.  The attacker shares this machine's two cores with both processes:
    # 99.9 % of the gaps stay under 50 ms; the longest measured here was 70 ms (a clean run's: a few ms).
    assert gaps[int(0.999 * len(gaps))] < 50_000 and gaps[-1] < 150_000, gaps[-5:]
