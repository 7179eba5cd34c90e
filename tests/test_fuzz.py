"""A fuzz harness: hostile datagrams at every port of both processes during a lockstep flight.

Seeded (the seed is printed, so a failure replays): random bytes, truncated and oversized frames, MAVLink 1
frames, and frames with a valid checksum and a random payload for every message id of the dialect (so
NaN, Inf, huge and negative fields).  The flight must not notice: no exception, the clean run's IAE to
the last digit, 99.9 % of the wall-clock gaps between two states under 50 ms, none over 150 ms (the attacker
runs on the same two cores).
"""
from __future__ import annotations

import os
import pathlib
import random
import socket

import pytest
import yaml

from mavlink_defs import dialect
from mavlink_defs.connection import free_udp_port
from mavlink_defs.gate import InboundGate
from mavlink_defs.tlog import read_tlog
from sim_bridge.harness import child_pids, launch_json, udp_ports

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
    code, summary, err = launch_json(["--no-plots", "--out", tmp_path / name, "--gcs-url",
                                      f"udpout:127.0.0.1:{free_udp_port()}", "--mission", _mission(tmp_path)],
                                     attack)
    assert code == 0, err[-3000:]
    return summary


def _ports(launch_pid: int) -> list:
    """Every UDP port of the run's two processes (the vehicle's two links, the companion's)."""
    return [port for pid in child_pids(launch_pid) for port in udp_ports(pid)]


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
    odo = [(t, m.time_usec) for t, m in read_tlog(pathlib.Path(fuzzed["run_dir"]) / "companion.tlog")
           if m.get_type() == "ODOMETRY"]
    # From the first state of the control-rate stream on (before it, ODOMETRY runs at its 30 Hz default while
    # the companion reads parameters and asks for the stream: gaps of 33 ms that are no stall).
    first = next(i for i in range(1, len(odo)) if odo[i][1] - odo[i - 1][1] == 5000)
    stamps = [t for t, _ in odo[first - 1:]]
    gaps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
    # us of wall clock between two states, the attacker on this machine's two cores with both processes (and the
    # test runner): 99.9 % of them under 50 ms; the longest measured 16-64 ms (the scheduler's, not the loop's).
    assert len(gaps) > 1000 and gaps[int(0.999 * len(gaps))] < 50_000 and gaps[-1] < 150_000, gaps[-5:]
