"""Speed of the tuning toolchain (pytest-benchmark).

Targets: ``tune auto`` for one loop under 60 s on 2 cores; the bounds of one frequency over the full
phase grid (73 phases, 125 plants, three specifications) under 50 ms.  The suite runs with
``--benchmark-disable``, so each benchmark runs once there as a plain test; measure with
``pytest tests/test_tuning_bench.py --benchmark-enable``.
"""
import pytest

from companion.control.gpc import design_gpc
from companion.control.params import ControllerParams
from companion.tuning.autotune import autotune
from companion.tuning.eso_select import select_omega_o
from companion.tuning.qft import SPECS, bounds_at, check_design, make_templates, phase_grid
from companion.tuning.spec import load_spec

pytestmark = pytest.mark.benchmark(group="tuning")

BASE = ControllerParams()
SPEC = load_spec()


@pytest.fixture(scope="module")
def position_templates():
    iv = select_omega_o(SPEC.position, "position")
    return make_templates(SPEC.position, 23.4, (iv.omega_o_min, iv.omega_o_max), BASE.T)


def test_bench_bounds_one_frequency_full_phase_grid(benchmark, position_templates):
    tp = position_templates
    i = list(tp.omega).index(5.0)
    phases = phase_grid(SPEC.position.qft.phase_step)
    b = benchmark(bounds_at, tp.P[i], 5.0, SPEC.position.qft, phases, SPECS, tp.nominal[i])
    assert b.components["combined"][0].shape == (73, 3 * tp.plants)
    assert tp.plants == 125


def test_bench_check_design(benchmark, position_templates):
    d = design_gpc(BASE.T, 200, 20, 0.001, 0.9)
    chk = benchmark(check_design, d, position_templates, SPEC.position.qft)
    assert chk.met


@pytest.mark.parametrize("loop", ["position", "attitude"])
def test_bench_tune_auto(benchmark, loop):
    res = benchmark.pedantic(autotune, args=(SPEC.loop(loop), getattr(BASE, loop), BASE.T, loop),
                             rounds=3, iterations=1)
    assert res.check.met
