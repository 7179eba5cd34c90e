"""The layout's rules (docs/architecture.md), checked on the source and on running processes."""
from __future__ import annotations

import ast
import pathlib
import re
import subprocess
import sys

import pytest

from mavlink_defs.connection import free_udp_port
from sim_bridge.harness import VehicleProcess

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "sim_bridge", "mavlink_defs")
GENERATED = {ROOT / "mavlink_defs" / "adrc_sitl.py"}


def _modules(package: str):
    return sorted(p for p in (ROOT / package).rglob("*.py") if p not in GENERATED)


def _imports(path: pathlib.Path):
    """Every module an import statement or an import_module/__import__ call with a literal name names."""
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
                yield node.lineno, str(node.args[0].value)


def test_companion_never_imports_the_simulator():
    bad = [f"{p.relative_to(ROOT)}:{line} imports {name}" for p in _modules("companion")
           for line, name in _imports(p) if name == "sim_bridge" or name.startswith("sim_bridge.")]
    assert bad == []


def test_the_wire_package_imports_neither_side():
    bad = [f"{p.relative_to(ROOT)}:{line} imports {name}" for p in _modules("mavlink_defs")
           for line, name in _imports(p) if name.split(".")[0] in ("companion", "sim_bridge")]
    assert bad == []


def test_the_packages_read_mavlinks_constants_from_the_projects_binding():
    """The binding (mavlink_defs/adrc_sitl.py) holds common.xml; a second 1.8 MB dialect module (pymavlink's
    common) costs every process tens of milliseconds at start-up."""
    bad = [f"{p.relative_to(ROOT)}:{line} imports {name}" for pkg in PACKAGES for p in _modules(pkg)
           for line, name in _imports(p) if name.startswith("pymavlink.dialects")]
    assert bad == []


IO_MODULES = {"socket", "select", "selectors", "subprocess", "time", "os", "pathlib", "yaml", "io", "shutil",
              "tempfile", "threading", "asyncio"}


def test_the_control_laws_do_no_io():
    bad = []
    for p in _modules("companion/control"):
        for line, name in _imports(p):
            if name.split(".")[0] in IO_MODULES:
                bad.append(f"{p.relative_to(ROOT)}:{line} imports {name}")
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", "") in ("open", "print", "input"):
                bad.append(f"{p.relative_to(ROOT)}:{node.lineno} calls {node.func.id}")
    assert bad == []


# Ids pymavlink names (commands, messages) and PX4's force-arm magic: written as numbers nowhere but in
# mavlink_defs/px4.py (the magic) and the generated binding.
RAW_IDS = {176: "MAV_CMD_DO_SET_MODE", 400: "MAV_CMD_COMPONENT_ARM_DISARM", 511: "MAV_CMD_SET_MESSAGE_INTERVAL",
           512: "MAV_CMD_REQUEST_MESSAGE", 519: "MAV_CMD_REQUEST_PROTOCOL_VERSION",
           520: "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES", 410: "MAV_CMD_GET_HOME_POSITION",
           331: "MAVLINK_MSG_ID_ODOMETRY", 21196: "mavlink_defs.px4.FORCE_MAGIC", 54000: "ADRC_ESO_STATE"}


def _raw_id_uses(tree):
    """Literal ids where MAVLink wants a command or message id: arguments of a pymavlink ``*_send`` (or of a
    helper named command/set_interval), comparisons with ``.command`` / ``get_msgId()``, ``_CMD_*``/``_MSG_*``
    names, and the force-arm magic anywhere."""
    def lits(node):
        return [n for n in ast.walk(node) if isinstance(n, ast.Constant) and type(n.value) is int
                and n.value in RAW_IDS]
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name.endswith("_send") or name in ("command", "set_interval", "command_long", "_command"):
                for a in node.args:
                    yield from lits(a)
        elif isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            if any((isinstance(x, ast.Attribute) and x.attr in ("command", "msgid")) or
                   (isinstance(x, ast.Call) and getattr(x.func, "attr", "") == "get_msgId") for x in sides):
                for x in sides:
                    yield from lits(x)
        elif isinstance(node, ast.Assign):
            names = [t.id for t in ast.walk(node) if isinstance(t, ast.Name) and isinstance(t.ctx, ast.Store)]
            if any(re.match(r"_?(CMD|MSG|MAV)_", n) for n in names):
                yield from lits(node.value)
        elif isinstance(node, ast.Constant) and node.value == 21196 and type(node.value) is int:
            yield node


def test_no_raw_mavlink_ids_where_pymavlink_has_a_name():
    bad = []
    for pkg in PACKAGES:
        for p in _modules(pkg):
            rel = p.relative_to(ROOT).as_posix()
            if rel == "mavlink_defs/px4.py":
                continue
            for node in _raw_id_uses(ast.parse(p.read_text())):
                bad.append(f"{rel}:{node.lineno}: {node.value} (use {RAW_IDS[node.value]})")
    assert sorted(set(bad)) == []


def test_one_home_each_for_profiles_instances_and_the_tlog_format():
    defs = {"PROFILES": [], "INSTANCES": []}
    packs = []
    for pkg in PACKAGES:
        for p in _modules(pkg):
            text = p.read_text()
            for name in defs:
                if re.search(rf"^{name}\s*=", text, re.M):
                    defs[name].append(p.relative_to(ROOT).as_posix())
            if re.search(r"""["']>Q["']""", text):   # the .tlog record's time stamp
                packs.append(p.relative_to(ROOT).as_posix())
    assert defs == {"PROFILES": ["companion/mission.py"], "INSTANCES": ["mavlink_defs/connection.py"]}
    assert packs == ["mavlink_defs/tlog.py"]


OUTSIDE = re.compile(r"DESIGN\.md|reference/[\w-]+\.md|\.\./shared|shared/(paper|reference)")


def test_no_reference_to_files_outside_the_repository():
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*") if p.suffix in (".py", ".yaml", ".xml")
             and p not in GENERATED]
    files += [ROOT / "README.md", ROOT / "pyproject.toml", *(ROOT / "docs").rglob("*.md")]
    bad = [f"{p.relative_to(ROOT)}:{i}" for p in files for i, line in enumerate(p.read_text().splitlines(), 1)
           if OUTSIDE.search(line)]
    assert bad == []


def test_a_running_companion_has_no_simulator_module_loaded(tmp_path):
    """``adrc-sitl companion`` (through the dispatcher) flies a mission; its import log names no sim_bridge."""
    port = free_udp_port()
    gcs = free_udp_port()
    vp = VehicleProcess(["--profile", "paper", "--lockstep", "--offboard-url", f"udpout:127.0.0.1:{port}",
                         "--gcs-url", f"udpout:127.0.0.1:{gcs}"])
    try:
        p = subprocess.run([sys.executable, "-X", "importtime", "-m", "companion.cli", "companion",
                            "--connect", f"udpin:127.0.0.1:{port}", "--mission", "setpoint",
                            "--result", str(tmp_path / "r.json")],
                           capture_output=True, text=True, timeout=120)
    finally:
        vp.stop()
    assert p.returncode == 0, p.stderr[-3000:]
    imported = [ln.rsplit("|", 1)[-1].strip() for ln in p.stderr.splitlines() if ln.startswith("import time:")]
    assert "companion.offboard.client" in imported and "companion.control.cascade" in imported
    assert [m for m in imported if m.startswith("sim_bridge")] == []


def test_the_dispatchers_own_commands_are_the_registered_ones():
    """companion.cli.BUILTIN (the dispatcher finds these without an entry-point scan) is this distribution's
    registration of adrc_sitl.commands, name for name and module for module; each module is a subcommand."""
    import importlib
    import importlib.metadata

    from companion import cli
    registered = {e.name: e.value.split(":")[0]
                  for e in importlib.metadata.distribution("adrc-sitl").entry_points if e.group == cli.GROUP}
    assert cli.BUILTIN == registered
    for module in registered.values():
        mod = importlib.import_module(module)
        assert callable(mod.add_arguments) and callable(mod.run), module


def test_a_builtin_command_starts_without_scanning_the_installed_distributions():
    """adrc-sitl launch --help (a builtin name): importlib.metadata, the scan's module, is never imported."""
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "companion.cli", "launch", "--help"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr[-2000:]
    imported = [ln.rsplit("|", 1)[-1].strip() for ln in p.stderr.splitlines() if ln.startswith("import time:")]
    assert "sim_bridge.launch.plan" in imported and "importlib.metadata" not in imported


@pytest.mark.slow
def test_a_launch_parses_each_file_once_per_process(tmp_path, monkeypatch):
    """Both children read only the run plan, once each (the launcher's own parses: test_configuration)."""
    monkeypatch.setenv("ADRC_SITL_TRACE_CONFIG", "1")
    p = subprocess.run([sys.executable, "-m", "companion.cli", "launch", "--mission", "setpoint", "--json",
                        "--no-plots", "--out", str(tmp_path), "--gcs-url", f"udpout:127.0.0.1:{free_udp_port()}"],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-3000:]
    # The launcher's stderr also carries the companion's lines (its plan.yaml parse, checked below).
    launcher = [pathlib.Path(ln.split()[-1]) for ln in p.stderr.splitlines() if ln.startswith("config: parsed")]
    assert sorted(f"{q.parent.name}/{q.name}" for q in launcher if q.name != "plan.yaml") == [
        "experiments/setpoint.yaml", "missions/setpoint.yaml", "profiles/paper.yaml"]
    (run_dir,) = tmp_path.iterdir()
    for child in ("vehicle", "companion"):
        parsed = [ln.split()[-1] for ln in (run_dir / f"{child}.log").read_text().splitlines()
                  if "config: parsed" in ln]
        assert parsed == [str((run_dir / "plan.yaml").resolve())], (child, parsed)


# The modules that design a flight's laws or run in its periods (companion.control.portable's contract):
# no BLAS/LAPACK (the @ operator, np.dot, np.linalg, ...) and none of numpy's SIMD transcendental loops.
FLIGHT_MODULES = [ROOT / "companion" / "reference.py", ROOT / "sim_bridge" / "dynamics.py",
                  ROOT / "sim_bridge" / "experiment.py", ROOT / "sim_bridge" / "inprocess.py",
                  ROOT / "sim_bridge" / "rotorcraft.py",
                  *(p for p in _modules("companion/control") if p.name not in ("portable.py", "shaping.py")),
                  *_modules("companion/offboard"), *_modules("sim_bridge/batch"), *_modules("sim_bridge/vehicle")]
MACHINE_DEPENDENT = {"dot", "vdot", "inner", "matmul", "einsum", "tensordot", "linalg", "sin", "cos", "tan", "exp",
                     "expm1", "log", "log1p", "log10", "log2", "power", "arctan", "arctan2", "arcsin", "arccos",
                     "tanh", "sinh", "cosh", "hypot", "float_power", "polyval", "convolve"}
# A diagnostic that no flight uses: the ESO's poles (an eigenvalue solve, reported by tune).
ALLOWED = {("eso.py", "poles")}


def test_flight_code_uses_no_machine_dependent_arithmetic():
    bad = []
    for p in FLIGHT_MODULES:
        tree = ast.parse(p.read_text(), str(p))
        for fn in [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.Module))]:
            if (p.name, getattr(fn, "name", None)) in ALLOWED:
                continue
            body = fn.body if isinstance(fn, ast.FunctionDef) else [s for s in fn.body
                                                                     if not isinstance(s, (ast.FunctionDef, ast.ClassDef))]
            for node in (n for s in body for n in ast.walk(s)):
                if isinstance(node, (ast.BinOp, ast.AugAssign)) and isinstance(node.op, ast.MatMult):
                    bad.append(f"{p.relative_to(ROOT)}:{node.lineno} uses @")
                elif (isinstance(node, ast.Attribute) and node.attr in MACHINE_DEPENDENT
                      and isinstance(node.value, ast.Name) and node.value.id in ("np", "numpy", "scipy")):
                    bad.append(f"{p.relative_to(ROOT)}:{node.lineno} uses {node.value.id}.{node.attr}")
    assert sorted(set(bad)) == []


def test_flight_and_design_code_adds_up_without_the_builtin_sum():
    """The builtin sum() compensates its rounding since Python 3.12, so a float sum's last bit would depend on the
    interpreter (the package supports 3.10 on): the flight code, the mission references, the airframes and the
    tuner add up with companion.control.portable.add_up (left to right, as sum() did before 3.12)."""
    modules = [*FLIGHT_MODULES, ROOT / "companion" / "mission.py", ROOT / "companion" / "airframe.py",
               *_modules("companion/tuning")]
    bad = [f"{p.relative_to(ROOT)}:{node.lineno}" for p in modules for node in ast.walk(ast.parse(p.read_text()))
           if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "sum"]
    assert bad == []
