"""Many senders and floods against the real-time vehicle: bounded peers and inbound work keep it on time."""
from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time

from pymavlink.dialects.v20 import common as mavlink

from mavlink_defs import dialect
from sim_bridge.harness import Client, VehicleProcess, free_udp_port


def _rate(client: Client, seconds: float) -> float:
    """Simulated seconds per wall second over ``seconds`` of ODOMETRY."""
    first = None
    t_end = time.monotonic() + seconds
    last = None
    while time.monotonic() < t_end:
        m = client.recv(0.2)
        if m is None or m.get_type() != "ODOMETRY":
            continue
        if first is None:
            first = (m.time_usec, time.monotonic())
        last = (m.time_usec, time.monotonic())
    assert first is not None and last is not None and last[1] > first[1]
    return (last[0] - first[0]) * 1e-6 / (last[1] - first[1])


@contextlib.contextmanager
def _realtime_vehicle(profile: str):
    """A real-time vehicle with ODOMETRY every period, its offboard and GCS clients: (process, off, gcs)."""
    po, pg = free_udp_port(), free_udp_port()
    off, gcs = Client(po), Client(pg)
    vp = VehicleProcess(["--profile", profile, "--realtime", "--offboard-url", f"udpout:127.0.0.1:{po}",
                         "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    try:
        assert off.wait("HEARTBEAT", 5) is not None
        assert off.set_interval(mavlink.MAVLINK_MSG_ID_ODOMETRY, 5000).result == mavlink.MAV_RESULT_ACCEPTED
        yield vp, off, gcs
    finally:
        vp.stop()
        off.close()
        gcs.close()


def test_twenty_thousand_one_frame_senders_leave_the_real_time_vehicle_on_time():
    with _realtime_vehicle("paper") as (vp, off, gcs):
        target = vp.ready["offboard"]
        mod = dialect.load()
        frame = bytes(mod.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mod.MAVLink(None, 200, 190)))
        done = threading.Event()
        sent = [0]

        def flood():
            while sent[0] < 20000:
                socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(200)]
                for s in socks:
                    s.sendto(frame, target)      # each from its own port: 200 new senders
                    s.close()
                sent[0] += len(socks)
            done.set()

        t = threading.Thread(target=flood, daemon=True)
        t.start()
        during = _rate(off, 3.0)
        t.join(30)
        after = _rate(off, 2.0)                 # 20 000 learned peers would each get every telemetry frame
        assert done.is_set() and sent[0] == 20000
        assert during > 0.9 and after > 0.95, (during, after)


def test_a_huge_gpc_redesign_does_not_stall_the_real_time_loop():
    """PARAM_SET ATT_GPC_N 5000 then ATT_GPC_NU 2000 (a 0.4 s design): designed off the control loop, so the
    loop that answers PARAM_SET (the control loop) answers within a few periods."""
    with _realtime_vehicle("realistic") as (vp, off, gcs):
        assert gcs.wait("HEARTBEAT", 5) is not None          # (the GCS link now knows the vehicle's address)
        INT32 = mavlink.MAV_PARAM_TYPE_INT32
        echoes = []
        for name, value in (("ATT_GPC_N", 5000), ("ATT_GPC_NU", 2000)):
            t0 = time.monotonic()
            m = gcs.param_set(name, value, INT32)
            echoes.append(time.monotonic() - t0)
            assert m is not None and struct.unpack("<i", struct.pack("<f", m.param_value))[0] == value
        # The loop that answers PARAM_SET is the control loop: designed in it, the answer to ATT_GPC_NU takes
        # 0.55-0.62 s (measured); off it, a few periods.
        assert max(echoes) < 0.1, echoes
        assert _rate(off, 1.0) > 0.97
