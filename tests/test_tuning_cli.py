"""``adrc-sitl tune``: output shapes, figures, and bad input (one line on stderr, exit code 2)."""
import json
import os
import subprocess
import sys

import pytest
import yaml

from companion.cli import main

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _spec(tmp_path, data, name="spec.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return str(p)


def _bad(capsys, argv, *needles):
    assert main(argv) == 2
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (n, err)
    return err


def test_eso_json_shape(capsys):
    assert main(["tune", "eso", "--loop", "position", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out) == ["loop", "omega_o_min", "omega_o_max", "plants"]
    assert out["loop"] == "position" and out["plants"] == 25
    assert 22.9 < out["omega_o_min"] < 23.9 and 66.0 < out["omega_o_max"] < 67.0


def test_eso_text_names_the_binding_constraints(capsys):
    assert main(["tune", "eso", "--loop", "attitude"]) == 0
    out = capsys.readouterr().out
    assert "(36)" in out and "(37)" in out and "[37.50, 66.67]" in out and "paper: [37.5, 66.7]" in out


def test_qft_json_and_exit_codes(capsys):
    assert main(["tune", "qft", "--loop", "position", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["met"] is True and rep["stable"] is True and rep["plants"] == 125
    row = {r["omega"]: r for r in rep["frequencies"]}
    assert set(row[5.0]) == {"omega", "stability", "output", "input", "tracking"}
    assert set(row[3.5]) == {"omega", "stability"}
    assert row[20.0]["output"]["met"] and row[20.0]["output"]["margin_db"] > 0
    # The paper's attitude loop misses robust stability: the check ran and failed -> exit 1.
    assert main(["tune", "qft", "--loop", "attitude", "--json"]) == 1
    rep = json.loads(capsys.readouterr().out)
    assert rep["met"] is False and rep["worst"]["spec"] == "stability"


def test_qft_with_a_params_file(tmp_path, capsys):
    p = _spec(tmp_path, {"position": {"gpc": {"lam": 0.001, "alpha": 0.9, "feedback": "measurement"}}}, "p.yaml")
    assert main(["tune", "qft", "--params", p]) == 0
    out = capsys.readouterr().out
    assert "feeds back y (eq. (28))" in out and "meets every bound" in out


def test_figures(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    d = tmp_path / "figs"
    assert main(["tune", "eso", "--loop", "position", "--plot", str(d)]) == 0
    assert main(["tune", "qft", "--loop", "position", "--plot", str(d)]) == 0
    names = sorted(p.name for p in d.glob("*.png"))
    assert names == ["fig10_position_templates.png", "fig11_position_bounds.png", "fig12_position_tracking.png",
                     "fig8_position_gp_bode.png", "fig9_position_gn_bode.png"]
    for p in d.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10000


def test_inverted_range(tmp_path, capsys):
    s = _spec(tmp_path, {"position": {"plant": {"m": [2.4, 1.6]}}})
    _bad(capsys, ["tune", "eso", "--loop", "position", "--spec", s], s, "position.plant.m", "inverted")


def test_empty_range(tmp_path, capsys):
    s = _spec(tmp_path, {"attitude": {"plant": {"kf": []}}})
    _bad(capsys, ["tune", "eso", "--loop", "attitude", "--spec", s], "attitude.plant.kf", "2 values, got 0")
    s = _spec(tmp_path, {"attitude": {"plant": {"J": []}}}, "j.yaml")
    _bad(capsys, ["tune", "eso", "--loop", "attitude", "--spec", s], "attitude.plant.J", "empty")


def test_unreachable_eso_specification(tmp_path, capsys):
    s = _spec(tmp_path, {"position": {"eso": {"m_n": -60.0}}})
    _bad(capsys, ["tune", "eso", "--loop", "position", "--spec", s], "position.eso", "unreachable", "(36)",
         "omega_o >= 23.4", "(37)", "omega_o <=")
    # The same spec makes qft and auto fail the same way.
    _bad(capsys, ["tune", "qft", "--spec", s], "unreachable")


@pytest.mark.parametrize("data,key,needle", [
    ({"position": {"qft": {"frequencies": [0.0, 1.0]}}}, "position.qft.frequencies", "not positive"),
    ({"position": {"qft": {"stability_frequencies": [-5.0]}}}, "position.qft.stability_frequencies", "not positive"),
    ({"position": {"eso": {"omega_p": [-1.0, 20.0]}}}, "position.eso.omega_p", "positive"),
    ({"position": {"qft": {"frequencies": []}}}, "position.qft.frequencies", "empty"),
    ({"position": {"qft": {"stability_frequencies": [1000.0]}}}, "position.qft.stability_frequencies", "Nyquist"),
    ({"position": {"qft": {"W_s": 0.9}}}, "position.qft.W_s", "out of range"),
    ({"position": {"search": {"alpha": [0.5, 1.0]}}}, "position.search.alpha", "below 1"),
    ({"position": {"bogus": 1}}, "position.bogus", "unknown key"),
])
def test_bad_spec_values(tmp_path, capsys, data, key, needle):
    s = _spec(tmp_path, data)
    _bad(capsys, ["tune", "qft", "--spec", s], key, needle)


def test_bad_files_and_paths(tmp_path, capsys):
    _bad(capsys, ["tune", "qft", "--params", str(tmp_path / "none.yaml")], "file not found")
    s = _spec(tmp_path, "position: {plant: [unclosed", "broken.yaml")
    _bad(capsys, ["tune", "eso", "--loop", "position", "--spec", s], "invalid YAML")
    p = _spec(tmp_path, {"position": {"gpc": {"N": 0}}}, "p.yaml")
    _bad(capsys, ["tune", "auto", "--loop", "position", "--params", p, "--out", str(tmp_path / "o.yaml")],
         "position.gpc.N")
    # Before the search (-v would print its progress first), with every law.
    for law in ("adrc-gpc", "adrc", "pid"):
        _bad(capsys, ["tune", "auto", "--loop", "position", "--law", law, "-v",
                      "--out", str(tmp_path / "no" / "dir" / "o.yaml")], "--out", "does not exist")


def test_bad_input_in_a_real_process_has_no_traceback(tmp_path):
    s = _spec(tmp_path, {"position": {"plant": {"kf": [0.02, 0.01]}}})
    env = dict(os.environ, PYTHONPATH=REPO)
    r = subprocess.run([sys.executable, "-m", "companion.cli", "tune", "eso", "--loop", "position", "--spec", s],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 2
    assert r.stdout == ""
    assert r.stderr.count("\n") == 1 and "inverted" in r.stderr and "Traceback" not in r.stderr
