"""One configuration path: partial overrides merge into the block they override, each file is read once.

A partial override (``attitude: {gpc: {lam: X}}``) changes only the keys it gives: the attitude loop keeps
its own N, Nu, alpha and omega_o (not the GPC or ESO block's generic defaults, which are the position
loop's), wherever the override comes from: a parameter file, a mission's ``control:`` block, ``--params``
(companion, vehicle, reproduce) or a vehicle parameter.
"""
from __future__ import annotations

import argparse
from dataclasses import replace

import pytest
import yaml

from companion import config
from companion.config import load_file, load_overrides
from companion.control.params import AttitudeLoopParams, ControllerParams, PositionLoopParams
from companion.control.schema import ConfigError, Overrides, build
from companion.flightplan import flight_plan_from_run_plan, load_flight_plan

PAPER = ControllerParams()


def _write(tmp_path, name, data):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return str(p)


def _changed(a, b, prefix=""):
    """The dotted field paths where two parameter trees differ."""
    import dataclasses
    if dataclasses.is_dataclass(a):
        out = []
        for f in dataclasses.fields(a):
            out += _changed(getattr(a, f.name), getattr(b, f.name), f"{prefix}.{f.name}" if prefix else f.name)
        return out
    return [] if a == b else [prefix]


OVERRIDES = [
    ({"attitude": {"gpc": {"lam": 1.0e-4}}}, ["attitude.gpc.lam"]),
    ({"attitude": {"eso": {"omega_o": 45.0}}}, ["attitude.eso.omega_o"]),
    ({"position": {"gpc": {"lam": 2.0e-3}}}, ["position.gpc.lam"]),
    ({"position": {"eso": {"omega_o": 30.0}}}, ["position.eso.omega_o"]),
    ({"attitude": {"pid": {"psi": {"kd": 25.0}}}}, ["attitude.pid.psi.kd"]),
]


@pytest.mark.parametrize("data, changed", OVERRIDES)
def test_a_params_file_changes_only_the_keys_it_gives(tmp_path, data, changed):
    p = _write(tmp_path, "params.yaml", data)
    merged = load_overrides(ControllerParams, p).apply(PAPER)
    assert _changed(PAPER, merged) == changed
    # Read on its own it is built over the paper's values, with each loop's own defaults kept.
    assert _changed(PAPER, load_file(ControllerParams, p)) == changed


def test_the_attitude_loop_keeps_its_own_defaults_not_the_blocks_generic_ones():
    att = build(AttitudeLoopParams, {"gpc": {"lam": 1e-4}, "eso": {"b0": 1.0}})
    assert (att.gpc.N, att.gpc.Nu, att.gpc.alpha, att.gpc.lam) == (1000, 200, 0.4, 1e-4)
    assert att.eso.omega_o == 37.5 and att.adrc.omega_c == 80.0
    pos = build(PositionLoopParams, {"gpc": {"alpha": 0.5}})
    assert (pos.gpc.N, pos.gpc.Nu, pos.gpc.lam, pos.gpc.alpha) == (200, 20, 0.001, 0.5)


def test_cross_field_rules_are_checked_on_the_merged_block():
    with pytest.raises(ConfigError, match=r"attitude\.gpc\.Nu: value 300 out of range; allowed \[1, N=200\]"):
        Overrides(ControllerParams, {"attitude": {"gpc": {"N": 200, "Nu": 300}}}, "f.yaml").apply(PAPER)
    # Nu = 150 alone is fine over the attitude loop's N = 1000.
    assert Overrides(ControllerParams, {"attitude": {"gpc": {"Nu": 150}}}).apply(PAPER).attitude.gpc.N == 1000


def test_unknown_keys_are_still_refused_with_their_path(tmp_path):
    p = _write(tmp_path, "params.yaml", {"attitude": {"gpc": {"lamda": 1e-4}}})
    with pytest.raises(ConfigError) as e:
        load_overrides(ControllerParams, p)
    assert str(e.value).startswith(p) and "attitude.gpc.lamda: unknown key" in str(e.value)


@pytest.mark.parametrize("data, changed", OVERRIDES)
def test_a_missions_control_block_and_params_layer_over_the_paper(tmp_path, data, changed):
    seg = [{"type": "hold", "duration": 1.0}]
    m = _write(tmp_path, "m.yaml", {"name": "m", "profile": "paper", "control": data, "segments": seg})
    assert _changed(PAPER, load_flight_plan(m).control) == changed
    plain = _write(tmp_path, "plain.yaml", {"name": "plain", "profile": "paper", "segments": seg})
    p = _write(tmp_path, "params.yaml", data)
    assert _changed(PAPER, load_flight_plan(plain, params=p).control) == changed
    # --params over a mission's block: both apply, the file's key wins where both set one.
    both = load_flight_plan(m, params=_write(tmp_path, "p2.yaml", {"attitude": {"adrc": {"omega_c": 60.0}}}))
    assert sorted(_changed(PAPER, both.control)) == sorted(changed + ["attitude.adrc.omega_c"])


def test_the_shipped_square_mission_flies_the_realistic_airframes_design_and_the_paper_profile_the_papers():
    from companion.config import AIRFRAME_DIR
    design = load_overrides(ControllerParams, AIRFRAME_DIR / "realistic.yaml").apply(PAPER)
    plan = load_flight_plan("square")
    assert plan.control == replace(design, position=replace(design.position, controller="adrc-gpc"))
    assert plan.control.attitude != PAPER.attitude and plan.control.position.gpc != PAPER.position.gpc
    assert load_flight_plan("square", profile="paper").control == PAPER


def test_a_run_plan_reads_back_to_the_same_flight():
    for name in ("square", "disturbance"):
        plan = load_flight_plan(name, controller="adrc")
        back = flight_plan_from_run_plan(yaml.safe_load(yaml.safe_dump(plan.blocks())), "plan.yaml")
        assert back.mission == plan.mission and back.control == plan.control
        if plan.experiment is not None:
            assert replace(back.experiment, conditions={}) == replace(plan.experiment, conditions={})


def _vehicle_args(**kw):
    ns = dict(plan=None, profile="realistic", config=None, params=None, seed=None)
    ns.update(kw)
    return argparse.Namespace(**ns)


@pytest.mark.parametrize("data, changed", [o for o in OVERRIDES if "attitude" in o[0]])
def test_the_vehicles_params_file_merges_over_the_airframe(tmp_path, data, changed):
    from sim_bridge.cli import load_configuration
    cfg = _write(tmp_path, "vehicle.yaml", {"attitude": {"adrc": {"omega_c": 70.0}}})
    _, airframe = load_configuration(_vehicle_args(config=cfg, profile="paper"))
    assert _changed(PAPER.attitude, airframe.attitude) == ["adrc.omega_c"]
    _, control = load_configuration(_vehicle_args(config=cfg, profile="paper",
                                                  params=_write(tmp_path, "p.yaml", data)))
    assert _changed(airframe, control) == changed


def test_a_vehicle_parameter_changes_only_its_field():
    from sim_bridge.params import ParamStore
    store = ParamStore(PAPER.attitude, T=PAPER.T)
    assert store.set("ATT_GPC_LAM", 1e-4) is None
    assert _changed(PAPER.attitude, store.attitude_params()) == ["gpc.lam"]
    assert store.set("ATT_ESO_WO", 45.0) is None
    assert _changed(PAPER.attitude, store.attitude_params()) == ["eso.omega_o", "gpc.lam"]


def test_reproduce_with_a_partial_params_file_keeps_the_other_values(tmp_path):
    """A file that only restates the paper's attitude lambda reproduces Table 2 exactly (it used to reset N,
    Nu and alpha of the attitude loop to the position loop's and diverge)."""
    from sim_bridge.reproduce import load_configs, reproduce_tables
    same = load_overrides(ControllerParams, _write(tmp_path, "p.yaml", {"attitude": {"gpc": {"lam": 1e-9}}}))
    ref = reproduce_tables(load_configs((2,)))["tables"]["2"]["ADRC-GPC"]
    got = reproduce_tables(load_configs((2,), params=same))["tables"]["2"]["ADRC-GPC"]
    assert got == ref


@pytest.mark.parametrize("content, words", [
    (b"\x00\x01\x02binary", "binary content"),
    (b"\xff\xfegarbage", "not a UTF-8 text file"),
    (b"[1, 2\n", "invalid YAML: line 2"),
    (b"- a\n- b\n", "expected a mapping at the top level"),
    (b"a: " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested too deeply"),
])
def test_broken_or_binary_yaml_is_one_line(tmp_path, content, words):
    p = tmp_path / "bad.yaml"
    p.write_bytes(content)
    with pytest.raises(ConfigError) as e:
        config.load_mapping(p)
    assert str(e.value).startswith(str(p)) and words in str(e.value) and "\n" not in str(e.value)


def test_launch_plans_by_reading_each_input_file_once(tmp_path):
    from sim_bridge.launch import add_arguments, plan_from_args
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    params = _write(tmp_path, "params.yaml", {"attitude": {"gpc": {"lam": 1e-8}}})
    config.PARSES.clear()
    plan = plan_from_args(parser.parse_args(["--mission", "circle", "--params", params, "--seed", "3"]))
    parsed = {k.rsplit("/", 2)[-2] + "/" + k.rsplit("/", 1)[-1]: n for k, n in config.PARSES.items()}
    assert parsed == {"missions/circle.yaml": 1, "experiments/circle.yaml": 1, "profiles/paper.yaml": 1,
                      f"{tmp_path.name}/params.yaml": 1}
    assert plan.vehicle.conditions.seed == 3 and plan.vehicle.conditions.noise.position_power == 5e-8
    assert plan.control.attitude.gpc.lam == 1e-8 and plan.control.attitude.gpc.N == 1000
    assert plan.control.attitude.controller == plan.control.position.controller == "adrc-gpc"


def test_the_position_law_is_cli_then_the_topmost_layer_then_the_mission(tmp_path):
    seg = [{"type": "hold", "duration": 1.0}]
    m = _write(tmp_path, "m.yaml", {"name": "m", "controller": "adrc", "segments": seg})
    assert load_flight_plan(m).controller == "adrc"
    pid = _write(tmp_path, "pid.yaml", {"position": {"controller": "pid"}})
    assert load_flight_plan(m, params=pid).controller == "pid"             # a layer's law beats the default
    assert load_flight_plan(m, params=pid, controller="adrc-gpc").controller == "adrc-gpc"   # --controller wins
    inline = _write(tmp_path, "m2.yaml", {"name": "m2", "controller": "adrc",
                                          "control": {"position": {"controller": "pid"}}, "segments": seg})
    assert load_flight_plan(inline).controller == "pid"


def test_a_rule_between_fields_is_checked_on_the_merged_values_not_at_load(tmp_path):
    """N: 150 alone breaks Nu <= N over the attitude loop's own Nu = 200, but not over an airframe with
    Nu = 10: the override is accepted at load and judged where it is applied."""
    o = load_overrides(ControllerParams, _write(tmp_path, "p.yaml", {"attitude": {"gpc": {"N": 150}}}))
    airframe = build(AttitudeLoopParams, {"gpc": {"N": 100, "Nu": 10}})
    assert o.apply(ControllerParams(attitude=airframe)).attitude.gpc.N == 150
    with pytest.raises(ConfigError, match=r"p\.yaml: attitude\.gpc\.Nu: value 200 out of range"):
        o.apply(PAPER)
