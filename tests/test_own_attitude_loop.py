"""tune qft|auto --inner-loop attitude: the position loop checked against the companion's own attitude loop (the
one --params gives), the loop its tilt commands really go through, not the ideal one the paper assumes."""
from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest

from companion.cli import main
from companion.config import load_file
from companion.control.cascade import AttitudeController
from companion.control.params import ControllerParams
from companion.tuning.inner import attitude_channels, channel_response
from companion.tuning.spec import load_spec
from sim_bridge.dynamics import QuadrotorDynamics

ROOT = pathlib.Path(__file__).resolve().parents[1]
REALISTIC = ROOT / "companion/airframes/realistic.yaml"


def _sweep(params: ControllerParams, w: float, amp: float = 0.02) -> np.ndarray:
    """Measured attitude / attitude set-point (roll, pitch) at w rad/s: the attitude law on the realistic vehicle
    (eq. (1)-(2), rotor voltages 0..9.8 V), hovering, the attitude read where the law reads it."""
    dyn = QuadrotorDynamics(voltage_limits=(0.0, 9.8))
    dyn.reset((0.0, 0.0, 10.0))
    law = AttitudeController(params.attitude, params.T)
    law.reset(0.0, 0.0, 0.0)
    T = params.T
    U1 = dyn.nominal.m * dyn.nominal.g
    n = int(round((4 * 2 * math.pi / w + 2.0) / T))
    ref, out = np.empty(n), np.empty((n, 2))
    for k in range(n):
        r = amp * math.sin(w * k * T)
        att = dyn.attitude
        ref[k], out[k] = r, att[:2]
        U2, U3, U4 = law.step((r, r, 0.0), att)
        dyn.advance((U1, U2, U3, U4), T)
    t = np.arange(n) * T
    sel = t >= t[-1] - 4 * 2 * math.pi / w
    E = np.exp(-1j * w * t[sel])
    return (out[sel] * E[:, None]).sum(axis=0) / (ref[sel] * E).sum()


@pytest.mark.parametrize("w", [1.0, 4.0, 10.0])
def test_the_attitude_channel_is_the_vehicles_own_attitude_response(w):
    """The channels --inner-loop attitude puts into the templates, fitted to the sampled closed loop of the
    realistic airframe's attitude design, are within 0.05 dB and 1 deg of a sine sweep of that law flying the
    vehicle of eq. (1)-(2) (with its rotor voltage limits) up to 10 rad/s."""
    params = load_file(ControllerParams, REALISTIC)
    channels = attitude_channels(params.attitude, load_spec("realistic").attitude.plant, params.T)
    assert [ch.name for ch in channels] == ["roll", "pitch", "thrust"]
    for H, ch in zip(_sweep(params, w), channels[:2]):
        Hm = channel_response(ch, [w])[0]
        assert abs(20 * math.log10(abs(H) / abs(Hm))) < 0.05
        assert abs(math.degrees(np.angle(H / Hm))) < 1.0


def _check(capsys, *extra):
    rc = main(["tune", "qft", "--loop", "position", "--spec", "realistic", "--params", str(REALISTIC), "--json",
               *extra])
    return rc, json.loads(capsys.readouterr().out)


def test_the_realistic_position_design_misses_robust_stability_against_its_own_attitude_loop(capsys):
    """Against the ideal inner loop it was designed for it meets every bound; against the attitude loop it
    flies (second order, about 11 rad/s) it misses robust stability by about 10 dB at 3.5 rad/s: the cascade
    ratio of 3 the spec asks did not stand for that separation (README, "Tracking a known reference").  The
    noise-to-command cap, the companion's own attitude loop's, stays checked."""
    rc, own = _check(capsys)
    assert (rc, own["met"]) == (0, True)
    rc, att = _check(capsys, "--inner-loop", "attitude")
    assert (rc, att["met"]) == (1, False)
    worst = att["worst"]
    assert worst["spec"] == "stability" and worst["omega"] == 3.5 and worst["margin_db"] < -5.0, worst
    assert "noise_command" in att["limits"] and "cascade" not in att["limits"]


def test_the_attitude_inner_loop_needs_an_adrc_gpc_attitude_law_in_params(tmp_path, capsys):
    """A PID attitude loop has no sampled model here; a position-only file (what tune auto --loop position
    writes) has no attitude loop, and would otherwise mean the paper's: one line each, exit 2."""
    pid = tmp_path / "pid.yaml"
    pid.write_text("attitude: {controller: pid}\n")
    position_only = tmp_path / "position.yaml"
    position_only.write_text("position: {eso: {omega_o: 2.0}}\n")
    for bad, words in ((pid, ("--inner-loop", "adrc-gpc")), (position_only, ("attitude", "position.yaml"))):
        assert main(["tune", "qft", "--loop", "position", "--params", str(bad), "--inner-loop", "attitude"]) == 2
        err = capsys.readouterr().err
        assert all(w in err for w in words) and err.count("\n") == 1, err
    # The same for the cascade specifications, which check the position loop against the attitude loop too.
    for cmd in (["qft"], ["auto", "--out", str(tmp_path / "never.yaml")]):
        assert main(["tune", *cmd, "--loop", "position", "--spec", "realistic", "--params", str(position_only)]) == 2
        err = capsys.readouterr().err
        assert "cascade" in err and "position.yaml" in err and err.count("\n") == 1, err
    assert not (tmp_path / "never.yaml").exists()
