"""The core alone, no ROS: it satisfies the bench's interface and lands."""

from emv_controller.closed_loop import simulate_event
from emv_controller.interface import ControllerCore
from emv_plant.models import make_model

from emv_pd_controller import PDController


def test_it_is_a_core_of_the_bench():
    m = make_model('hoffmann2003')
    assert isinstance(PDController(m, 1.0e-4, m.default_supply), ControllerCore)


def test_it_lands_on_the_lower_seat_from_a_held_upper_seat():
    m = make_model('hoffmann2003')
    core = PDController(m, 1.0e-4, m.default_supply)
    result = simulate_event(core, m, samples=200, settle=5, held=True)
    assert result.contact is not None and result.contact.seat == -1
    assert core.phase == 'landed'


def test_what_it_landed_it_holds():
    m = make_model('hoffmann2003')
    core = PDController(m, 1.0e-4, m.default_supply)
    result = simulate_event(core, m, samples=200, settle=60, held=True)
    assert result.simulator.seat == -1          # still on the seat 6 ms later
