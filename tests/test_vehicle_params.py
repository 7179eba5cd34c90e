"""The MAVLink parameter protocol as QGroundControl and MAVProxy use it, and what a change does."""
from __future__ import annotations

import math
import time
import struct

import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink

from companion.control.params import ControllerParams
from sim_bridge.config import load_vehicle_config
from sim_bridge.harness import Client, VehicleProcess, free_udp_port
from sim_bridge.params import PARAM_SPECS, ParamStore
from sim_bridge.vehicle import Vehicle

INT32, REAL32 = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32


@pytest.fixture
def vehicle(tmp_path):
    store = tmp_path / "params.yaml"
    cfg = tmp_path / "vehicle.yaml"
    cfg.write_text(f"param_file: {store}\n")
    po, pg = free_udp_port(), free_udp_port()
    off, gcs = Client(po), Client(pg)
    args = ["--profile", "paper", "--realtime", "--config", cfg,
            "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{pg}"]
    vp = VehicleProcess(args)
    try:
        assert off.wait("HEARTBEAT", 5) and gcs.wait("HEARTBEAT", 5)   # learn the vehicle's address
        yield vp, off, gcs, args, store
    finally:
        vp.stop()
        off.close()
        gcs.close()


def _name(m):
    return m.param_id if isinstance(m.param_id, str) else m.param_id.decode()


def _int(m):
    return struct.unpack("<i", struct.pack("<f", m.param_value))[0]


def test_names_are_px4_style():
    names = [s.name for s in PARAM_SPECS]
    assert len(set(names)) == len(names)
    assert all(len(n) <= 16 and n.upper() == n for n in names)
    for n in ("MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "ATT_CTRL", "ATT_ESO_WO", "ATT_ESO_B0",
              "ATT_ADRC_WC", "ATT_GPC_N", "ATT_GPC_NU", "ATT_GPC_LAM", "ATT_GPC_ALPHA", "ATT_PID_R_P",
              "ATT_PID_P_D", "ATT_PID_Y_I"):
        assert n in names


def test_parameter_list_downloads_completely(vehicle):
    _, off, gcs, *_ = vehicle
    gcs.mav.param_request_list_send(1, 1)
    got = {}
    count = None
    while True:
        m = gcs.wait("PARAM_VALUE", 2)
        if m is None:
            break
        count = m.param_count
        got[m.param_index] = m
        if len(got) == count:
            break
    assert count == len(PARAM_SPECS) and sorted(got) == list(range(count))
    by_name = {_name(m): m for m in got.values()}
    assert by_name["MPC_THR_HOVER"].param_value == pytest.approx(0.05) and by_name["MPC_THR_HOVER"].param_type == REAL32
    assert by_name["ATT_GPC_N"].param_type == INT32 and _int(by_name["ATT_GPC_N"]) == 1000   # bytewise int32
    assert _int(by_name["ATT_CTRL"]) == 0 and _int(by_name["COM_OBL_RC_ACT"]) == 0
    # Read by index gives the same entry.
    i = by_name["ATT_ESO_WO"].param_index
    gcs.mav.param_request_read_send(1, 1, b"", i)
    m = gcs.wait("PARAM_VALUE", 2, lambda m: m.param_index == i)
    assert _name(m) == "ATT_ESO_WO" and m.param_value == pytest.approx(37.5)


def test_set_read_back_refuse_and_persist(vehicle):
    vp, off, gcs, args, store = vehicle
    m = off.param_set("ATT_ESO_WO", 50.0)
    assert m.param_value == pytest.approx(50.0)
    assert off.param_get("ATT_ESO_WO").param_value == pytest.approx(50.0)
    m = off.param_set("ATT_GPC_N", 600, INT32)
    assert m.param_type == INT32 and _int(m) == 600
    # Out of range: PARAM_VALUE with the old value and a STATUSTEXT.
    off.skipped.clear()
    m = off.param_set("ATT_GPC_ALPHA", 1.5)
    assert m.param_value == pytest.approx(0.4)
    texts = [t.text for t in off.skipped if t.get_type() == "STATUSTEXT"]
    assert any("ATT_GPC_ALPHA" in t and "out of range" in t for t in texts), texts
    off.skipped.clear()
    m = off.param_set("SIH_WIND_N", 3.0)                            # PX4 SIH's wind: only with an airspeed
    assert m.param_value == 0.0
    texts = [t.text for t in off.skipped if t.get_type() == "STATUSTEXT"]
    assert "SIH_WIND_N: wind needs a rotor airframe, e.g. x500" in texts, texts
    off.skipped.clear()
    m = off.param_set("SIH_MASS", 5.0)                              # PX4 SIH's airframe: what is flown, read-only
    assert m.param_value == pytest.approx(2.0)                      # the paper's Table 1
    texts = [t.text for t in off.skipped if t.get_type() == "STATUSTEXT"]
    assert "SIH_MASS: read-only: the simulated airframe's" in texts, texts
    m = off.param_set("ATT_GPC_NU", 700, INT32)                     # Nu <= N = 600
    assert _int(m) == 200
    m = off.param_set("ATT_CTRL", 2, INT32)                         # PID
    assert _int(m) == 2
    # The attitude loop now runs the PID law: the observer telemetry says so (no ESO: NaN).
    eso = off.wait("ADRC_ESO_STATE", 3, lambda e: e.controller == 2)
    assert eso is not None and all(math.isnan(z) for z in eso.z3)
    # Persisted (by the vehicle's writer thread, off the control period), and read at the next start.
    want = {"ATT_CTRL": 2, "ATT_ESO_WO": 50.0, "ATT_GPC_N": 600}
    deadline = time.monotonic() + 3
    while (saved := yaml.safe_load(store.read_text()) if store.exists() else None) != want and \
            time.monotonic() < deadline:
        time.sleep(0.02)
    assert saved == want
    vp.stop()
    vp2 = VehicleProcess(args)
    try:
        assert off.wait("HEARTBEAT", 5)
        assert off.param_get("ATT_GPC_N") is not None and _int(off.param_get("ATT_GPC_N")) == 600
    finally:
        vp2.stop()


def test_gpc_change_redesigns_the_law_at_once():
    v = Vehicle(load_vehicle_config("paper"), ControllerParams())
    law = v.att.channels[0]
    assert law.gpc.design.N == 1000
    assert v.set_param("ATT_GPC_N", 400) is None
    assert v.set_param("ATT_GPC_LAM", 1e-6) is None
    v.begin_period()
    # N Nu = 80 000: designed off the control loop, the old law flying until the new one is ready.
    deadline = time.monotonic() + 10
    while v.att.channels[0] is law and time.monotonic() < deadline:
        time.sleep(0.001)
        v.begin_period()
    new = v.att.channels[0]
    assert new is not law and new.gpc.design.N == 400 and new.gpc.design.lam == pytest.approx(1e-6)
    assert v.set_param("ATT_CTRL", 1) is None
    v.begin_period()
    assert type(v.att.channels[0]).__name__ == "ADRCController"


@pytest.mark.parametrize("profile, jerk", [("realistic", 1.0), ("x500", 8.0)])
def test_a_velocity_set_points_ramp_takes_mpc_jerk_max_as_set(profile, jerk):
    """MPC_JERK_MAX: the realistic profile's 1 m/s^3, PX4's default 8 on the x500, set within PX4's range; the
    vehicle's velocity set-point reference reads it each period, so its acceleration rises at the value set."""
    from sim_bridge.vehicle.offboard import PositionTarget
    v = Vehicle(load_vehicle_config(profile), ControllerParams())
    assert v.params.values["MPC_JERK_MAX"] == jerk
    assert v.set_param("MPC_JERK_MAX", 0.1) is not None            # below PX4's range (0.5..500): refused
    assert v.set_param("MPC_JERK_MAX", 2.0) is None
    v.sp_target = PositionTarget(None, (0.5, 0.0, 0.0), None, None, None)
    got = []
    for _ in range(3):
        v._offboard_reference()
        got.append(v._velocity_ramp.v[0])
    T = v.T
    assert got == pytest.approx([2.0 * T * T * k for k in (1, 3, 6)])   # the acceleration rising at 2 m/s^3


def test_param_store_checks():
    s = ParamStore()
    assert s.set("COM_OF_LOSS_T", 61) and s.get("COM_OF_LOSS_T") == 1.0
    assert s.set("COM_OBL_RC_ACT", 2.5) and s.set("COM_OBL_RC_ACT", 4) is None
    assert s.set("ATT_ESO_WO", 0.0) and s.set("NO_SUCH_PARAM", 1.0) == "unknown parameter"
    assert s.set("MPC_THR_HOVER", math.nan)


def test_airframe_attitude_loop_from_the_vehicle_config_and_a_params_file_over_it(tmp_path):
    """``attitude:`` in a vehicle config sets the airframe's attitude loop; a partial ``--params`` file is
    applied over it (what it gives wins, the rest stays the airframe's)."""
    cfg = tmp_path / "vehicle.yaml"
    cfg.write_text("attitude: {gpc: {lam: 1.0e-4}, eso: {omega_o: 40.0}}\n")
    params = tmp_path / "params.yaml"
    params.write_text("attitude: {gpc: {lam: 1.0e-6}}\n")
    for extra, lam, wo in (([], 1e-4, 40.0), (["--params", params], 1e-6, 40.0)):
        po, pg = free_udp_port(), free_udp_port()
        off, gcs = Client(po), Client(pg)
        vp = VehicleProcess(["--profile", "realistic", "--realtime", "--config", cfg, *extra,
                             "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{pg}"])
        try:
            assert off.wait("HEARTBEAT", 5)
            assert off.param_get("ATT_GPC_LAM").param_value == pytest.approx(lam, rel=1e-6)
            assert off.param_get("ATT_ESO_WO").param_value == pytest.approx(wo, rel=1e-6)
        finally:
            vp.stop()
            off.close()
            gcs.close()


def test_airframe_attitude_config_is_validated(tmp_path):
    from companion.control.schema import ConfigError
    cfg = tmp_path / "vehicle.yaml"
    cfg.write_text("attitude: {gpc: {lam: -1}}\n")
    with pytest.raises(ConfigError, match=r"attitude\.gpc\.lam: value -1.0 out of range"):
        load_vehicle_config("realistic", str(cfg))


def test_parameter_saving_never_blocks_the_caller_and_keeps_the_newest(tmp_path, monkeypatch):
    """A slow disk (each save 0.3 s here) does not hold PARAM_SET (the control loop): the writer thread saves
    the newest values; a failing save is reported once, after the fact."""
    store = tmp_path / "params.yaml"
    s = ParamStore(persist_path=store)
    real = yaml.safe_dump

    def slow_dump(*a, **k):
        time.sleep(0.3)
        return real(*a, **k)
    monkeypatch.setattr(yaml, "safe_dump", slow_dump)
    t0 = time.monotonic()
    for v in (0.5, 0.6, 0.7, 0.8):
        assert s.set("COM_OF_LOSS_T", v) is None
    assert time.monotonic() - t0 < 0.2                       # four saves would take 1.2 s in the caller
    assert s.flush(5.0)
    assert yaml.safe_load(store.read_text()) == {"COM_OF_LOSS_T": 0.8}
    monkeypatch.setattr(yaml, "safe_dump", real)
    bad = ParamStore(persist_path=tmp_path / "no-such-dir" / "params.yaml")
    assert bad.set("COM_OF_LOSS_T", 2.0) is None and bad.get("COM_OF_LOSS_T") == 2.0   # set, not saved
    assert bad.flush(5.0)
    notice = bad.take_persist_notice()
    assert notice and "cannot save parameters" in notice and bad.take_persist_notice() is None


@pytest.mark.parametrize("profile", ["paper", "x500"])
def test_sih_mass_and_inertia_are_the_flown_airframes_and_the_attitude_esos_torque(profile):
    """SIH_MASS, SIH_IXX, SIH_IYY, SIH_IZZ (PX4 SIH's names) give what the vehicle flies, a perturbed draw's too;
    the vehicle's own ADRC_ESO_STATE carries z3 times that inertia, the torque in N m, through the binding."""
    from companion.control.schema import ConfigError
    from mavlink_defs import dialect
    from sim_bridge import telemetry
    from sim_bridge.dynamics import Perturbation
    import dataclasses
    cfg = load_vehicle_config(profile)
    v = Vehicle(cfg)
    true = v.dyn.true
    want = (true.mass, *true.inertia) if profile == "x500" else (true.m, true.Jx, true.Jy, true.Jz)
    assert tuple(v.params.get(n) for n in ("SIH_MASS", "SIH_IXX", "SIH_IYY", "SIH_IZZ")) == want
    if profile == "paper":
        assert want == (2.0, 1.25, 1.25, 2.5)                       # Table 1
    else:
        from companion.airframe import load_airframe
        assert want[0] == pytest.approx(load_airframe("x500").mass)  # the airframe file's 2.064 kg
    assert v.set_param("SIH_IZZ", 1.0) == "read-only: the simulated airframe's" and v.params.get("SIH_IZZ") == want[3]
    if profile == "paper":
        heavy = dataclasses.replace(cfg, conditions=dataclasses.replace(
            cfg.conditions, perturbation=Perturbation(m=0.2, Jx=-0.1)))
        assert Vehicle(heavy).params.get("SIH_MASS") == pytest.approx(2.4)
        v.att.telemetry = lambda: [(0.0, 0.0, 0.5, 0.0), (0.0, 0.0, -2.0, 0.0), (0.0, 0.0, 1.0, 0.0)]
        mod = dialect.load()
        msg = mod.MAVLink(None, 1, 1).parse_char(telemetry.adrc_eso_state(v, mod).pack(mod.MAVLink(None, 1, 1)))
        assert list(msg.disturbance) == pytest.approx([1.25 * 0.5, 1.25 * -2.0, 2.5 * 1.0])
    with pytest.raises(ConfigError, match="SIH_MASS"):
        Vehicle(dataclasses.replace(cfg, params={"SIH_MASS": 3.0}))
