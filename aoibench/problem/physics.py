"""Physics of P1 (docs/problem.md §3): rotor power, energy quanta, relay energy, coverage radius.

Pure functions of plain numbers (of numpy arrays element-wise); the instance model calls them
once per instance to build its per-slot cost and coverage tables, so nothing here is on the
simulator's hot path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

FloatOrArray = TypeVar("FloatOrArray", float, np.ndarray)

# ceil() is taken with this tolerance below the integer (docs/problem.md §3), so that a cost that is
# an integer up to rounding noise is not charged one quantum more.
CEIL_TOL = 1e-9
# A device is covered when the horizontal distance is <= R_d + COVER_TOL (docs/problem.md §3).
COVER_TOL = 1e-9


@dataclass(frozen=True)
class Rotor:
    """Rotary-wing power model of Eq. (1) with the paper's Table I values."""

    blade_profile_w: float = 99.66  # P0
    induced_w: float = 120.16  # P1
    tip_speed_mps: float = 120.0  # U_tip
    mean_induced_velocity_mps: float = 0.002  # mu0, as printed in Table I
    fuselage_drag_ratio: float = 0.48  # d0
    air_density: float = 1.225  # rho
    rotor_solidity: float = 0.0001  # s0
    rotor_disc_area_m2: float = 0.5  # B


@dataclass(frozen=True)
class Radio:
    """Radio model of Eqs. (2), (3) and (6)."""

    beta0_db: float = -30.0  # channel gain at 1 m; -30 dB, see docs/problem.md §3
    bandwidth_hz: float = 1.0e6  # BW
    packet_bits: float = 5.0e6  # M
    noise_dbm: float = -100.0  # sigma^2
    bs_height_m: float = 15.0  # h_bs


def rotor_power_w(speed_mps: float, rotor: Rotor) -> float:
    """Propulsion power P(V) of Eq. (1), evaluated literally in float64.

    With mu0 = 0.002 m/s the induced term sqrt(sqrt(1 + V^4/(4 mu0^4)) - V^2/(2 mu0^2)) cancels
    to exactly 0.0 in float64 at V = 25 (its true value is about 8e-5), which is how
    docs/problem.md's P(25) = 112.866 W arises. The per-slot quanta do not depend on it (3
    either way).
    """
    v = float(speed_mps)
    r = rotor
    blade = r.blade_profile_w * (1.0 + 3.0 * v**2 / r.tip_speed_mps**2)
    mu2 = r.mean_induced_velocity_mps**2
    inner = math.sqrt(1.0 + v**4 / (4.0 * mu2**2)) - v**2 / (2.0 * mu2)
    induced = r.induced_w * math.sqrt(max(inner, 0.0))
    drag = 0.5 * r.fuselage_drag_ratio * r.air_density * r.rotor_solidity * r.rotor_disc_area_m2
    return blade + induced + drag * v**3


def db_to_linear(db: float) -> float:
    return 10.0 ** (db / 10.0)


def dbm_to_watt(dbm: float) -> float:
    return 10.0 ** ((dbm - 30.0) / 10.0)


def snr_factor(radio: Radio) -> float:
    """2^(M/BW) - 1, the SNR a packet of M bits needs in one slot."""
    return 2.0 ** (radio.packet_bits / radio.bandwidth_hz) - 1.0


def relay_energy_j(x_m: FloatOrArray, y_m: FloatOrArray, altitude_m: float, radio: Radio
                   ) -> FloatOrArray:
    """Energy E_u of Eq. (3) to relay one packet from a UAV above (x, y) to the BS at (0, 0);
    element-wise for arrays of positions."""
    beta0 = db_to_linear(radio.beta0_db)
    gain = beta0 / ((altitude_m - radio.bs_height_m) ** 2 + x_m**2 + y_m**2)
    return dbm_to_watt(radio.noise_dbm) / gain * snr_factor(radio)


def coverage_radius_m(tx_power_w: float, altitude_m: float, radio: Radio) -> float:
    """Horizontal coverage radius R_d of Eq. (6); 0 when the root's argument is <= 0."""
    beta0 = db_to_linear(radio.beta0_db)
    arg = beta0 * tx_power_w / (snr_factor(radio) * dbm_to_watt(radio.noise_dbm)) - altitude_m**2
    return math.sqrt(arg) if arg > 0.0 else 0.0


def tx_power_for_radius(radius_m: float, altitude_m: float, radio: Radio) -> float:
    """Inverse of `coverage_radius_m`: the transmit power giving a horizontal radius."""
    beta0 = db_to_linear(radio.beta0_db)
    return (radius_m**2 + altitude_m**2) * snr_factor(radio) * dbm_to_watt(radio.noise_dbm) / beta0


def ceil_quanta(x: float) -> int:
    """ceil() with the tolerance of docs/problem.md of 1e-9 below the integer."""
    return int(math.ceil(x - CEIL_TOL))
