"""A plant that is not its design model: scale factors, coil heating, and a
controller side that never sees them."""

import re
from pathlib import Path

import pytest

from emv_common.parameters import ParameterError
from emv_plant.models import MODELS, make_model
from emv_plant.models.base import SCALE_NAMES, ModelParameterError
from emv_plant.parameters import check
from emv_plant.plant import Plant

_SRC = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src'


@pytest.mark.parametrize('name', sorted(MODELS))
def test_every_scale_multiplies_what_the_model_documents(name):
    model = make_model(name)
    assert set(model.scales) == set(SCALE_NAMES)
    for scale, attrs in model.scales.items():
        plant = model.scaled(**{scale: 1.25})
        for attr in attrs:
            assert getattr(plant, attr) == pytest.approx(1.25 * getattr(model, attr))
        untouched = {a for other in model.scales.values() for a in other} - set(attrs)
        assert all(getattr(plant, a) == getattr(model, a) for a in untouched)
    assert model.scaled().derivatives(model.seated_state(1, 0.0), 1.0, 0.0, 0.0) == \
        model.derivatives(model.seated_state(1, 0.0), 1.0, 0.0, 0.0)
    with pytest.raises(ModelParameterError, match='unknown scale'):
        model.scaled(friction=2.0)
    with pytest.raises(ModelParameterError, match='> 0'):
        model.scaled(mass=0.0)


def test_scales_change_the_physics():
    nominal = make_model('hoffmann2003')
    heavy = nominal.scaled(mass=1.1)
    s = [0.0, 1.0, 0.0, 0.0]
    assert heavy.derivatives(s, 0.0, 0.0, 0.0)[1] == pytest.approx(
        nominal.derivatives(s, 0.0, 0.0, 0.0)[1] / 1.1)
    hot = nominal.scaled(resistance=1.05)
    s = [0.0, 0.0, 0.1, 0.0]
    assert hot.derivatives(s, 0.0, 0.0, 0.0)[2] == pytest.approx(
        1.05 * nominal.derivatives(s, 0.0, 0.0, 0.0)[2])


@pytest.mark.parametrize('bad', [{'mass_scale': 0.0}, {'inductance_scale': 20.0},
                                 {'resistance_drift': 2000.0}, {'damping_scale': 'x'}])
def test_deviations_are_validated_like_every_parameter(bad):
    with pytest.raises(ParameterError, match=list(bad)[0]):
        check(bad)


def test_resistance_drift_grows_the_coil_resistance_with_plant_time():
    plant = Plant(check({'model': 'peterson2006', 'resistance_scale': 1.05,
                         'resistance_drift': 10.0}))
    r0 = make_model('peterson2006').r * 1.05
    for _ in range(1000):                 # 0.1 s of plant time
        plant.command(plant.sim.n, 0.0, 0.0)
    # the sample just integrated ran at the factor of its start, 1 + 0.1 * 0.0999
    assert plant.model.r == pytest.approx(r0 * (1.0 + 0.1 * 0.0999))
    assert plant.status()['resistance_factor'] == pytest.approx(1.01)


def test_no_controller_side_module_reads_the_plant_deviation():
    """Controllers, estimators and learners are designed from the nominal model:
    none of their modules names a scale or the drift."""
    pattern = re.compile(r'(mass|damping|stiffness|resistance|inductance)_scale|'
                         r'resistance_drift|\.scaled\(')
    for package in ('emv_controller', 'emv_ilc'):
        for path in (_SRC / package / package).glob('*.py'):
            assert not pattern.search(path.read_text()), path


def test_the_run_designs_the_controller_on_the_nominal_model(monkeypatch):
    import emv_bringup.run as run_module
    import emv_controller.inner_loop as inner_loop   # the run designs as the node does
    seen = []
    real = inner_loop.make_controller

    def spy(name, model, *args, **options):
        seen.append(model)
        return real(name, model, *args, **options)
    monkeypatch.setattr(inner_loop, 'make_controller', spy)
    run_module.run(run_module.RunConfig(cycles=1, ilc=False,
                                        plant={'mass_scale': 1.2, 'resistance_scale': 0.9}))
    nominal = make_model('hoffmann2003')
    assert seen and seen[0].mass == nominal.mass and seen[0].resistance == nominal.resistance
