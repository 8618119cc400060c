"""Conformance of the physics with values computed by hand from docs/problem.md §3."""

import math

import pytest

from aoibench.problem import physics
from aoibench.problem.physics import Radio, Rotor


def test_rotor_power_matches_spec():
    assert physics.rotor_power_w(25.0, Rotor()) == pytest.approx(112.866, abs=5e-4)
    assert physics.rotor_power_w(0.0, Rotor()) == pytest.approx(219.82, abs=1e-9)


def test_flight_quanta_per_slot(make_instance):
    t = make_instance().tables
    assert t.e_fly == pytest.approx(2.2573, abs=1e-4)
    assert t.e_hover == pytest.approx(4.3964, abs=1e-4)
    # [cell, moved, scheduled]: 3 quanta flying, 5 hovering, relay adds < 1e-4 everywhere
    assert set(t.cost[:, 1, :].ravel()) == {3}
    assert set(t.cost[:, 0, :].ravel()) == {5}
    assert t.relay.max() < 1e-4
    assert t.c_fly == 3


def test_coverage_radius_at_3mw():
    assert physics.coverage_radius_m(0.003, 100.0, Radio()) == pytest.approx(978.64, abs=5e-3)
    # the root's argument <= 0 gives no coverage at all
    assert physics.coverage_radius_m(1e-9, 100.0, Radio()) == 0.0
    r = 431.0
    p = physics.tx_power_for_radius(r, 100.0, Radio())
    assert physics.coverage_radius_m(p, 100.0, Radio()) == pytest.approx(r)


def test_relay_energy_by_hand():
    # sigma^2 = 1e-13 W, g = 1e-3 / (85^2 + 300^2 + 400^2), 2^5 - 1 = 31
    e = physics.relay_energy_j(300.0, 400.0, 100.0, Radio())
    assert e == pytest.approx(1e-13 * (85**2 + 300**2 + 400**2) / 1e-3 * 31)


def test_ceil_tolerance():
    assert physics.ceil_quanta(3.0 + 1e-12) == 3
    assert physics.ceil_quanta(3.0 + 1e-6) == 4
    assert physics.ceil_quanta(2.2573) == 3
    assert physics.ceil_quanta(math.nextafter(5.0, 0.0)) == 5
