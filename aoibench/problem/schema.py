"""The instance file schema of docs/problem.md §6 (the YAML boundary; pydantic lives only here).

Every key is optional and an unknown key is an error. Cross-field rules (devices fit in the
grid, no duplicate cells, start depots in range) are checked in `aoibench.problem.instance`,
which turns a validated `InstanceFile` into the frozen `Instance` the rest of the code uses.
"""

from __future__ import annotations

import re
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field
from pydantic_core import PydanticCustomError

# A cell [i, j] in YAML: exactly two integers.
Cell = Annotated[list[int], Field(min_length=2, max_length=2)]


# An instance name goes into file names (plans, figures, checkpoints), so it is one plain file
# name: no separator, no NUL or newline, no "..", nothing a shell or file system reads specially.
NAME_MAX = 128
NAME_RULE = f"1-{NAME_MAX} characters from A-Z a-z 0-9 . _ -, not starting with '.' or '-'"
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")


def name_problem(value: object) -> str | None:
    """Why `value` is not a usable instance name, or None when it is one."""
    if not isinstance(value, str):
        return f"expected a string, got {type(value).__name__}"
    if not 1 <= len(value) <= NAME_MAX:
        return f"expected {NAME_RULE} (got {len(value)} characters)"
    if _NAME.fullmatch(value) is None:  # fullmatch: "$" would let a trailing newline through
        return f"expected {NAME_RULE}"
    return None


def _valid_name(value: str) -> str:
    problem = name_problem(value)
    if problem is not None:
        raise PydanticCustomError("instance_name", problem)
    return value


InstanceName = Annotated[str, AfterValidator(_valid_name)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class GridFile(_Strict):
    size: int = Field(11, ge=1, le=201, description="cells per side, n")
    cell_m: float = Field(100.0, gt=0, description="cell size r_g in metres")


class UavFile(_Strict):
    count: int = Field(1, ge=1, le=64)
    altitude_m: float = Field(100.0, gt=0)
    speed_mps: float = Field(25.0, gt=0)
    start_depots: list[int] | None = None


class DevicesFile(_Strict):
    count: int | None = Field(None, ge=0, le=10_000)
    seed: int | None = Field(None, ge=0)
    cells: list[Cell] | None = None
    weights: float | list[float] = 1.0
    tx_power_w: float | list[float] = 0.003
    coverage_radius_m: float | list[float] | None = None


class EnergyFile(_Strict):
    battery_j: float = Field(10000.0, gt=0)
    quanta: int = Field(200, ge=1, le=10_000_000)


class RotorFile(_Strict):
    blade_profile_w: float = 99.66
    induced_w: float = 120.16
    tip_speed_mps: float = Field(120.0, gt=0)
    mean_induced_velocity_mps: float = Field(0.002, gt=0)
    fuselage_drag_ratio: float = 0.48
    air_density: float = 1.225
    rotor_solidity: float = 0.0001
    rotor_disc_area_m2: float = 0.5


class RadioFile(_Strict):
    beta0_db: float = -30.0
    bandwidth_hz: float = Field(1.0e6, gt=0)
    packet_bits: float = Field(5.0e6, gt=0)
    noise_dbm: float = -100.0
    bs_height_m: float = 15.0


class InstanceFile(_Strict):
    name: InstanceName | None = None
    grid: GridFile = GridFile()
    horizon: int = Field(60, ge=1, le=100_000)
    directions: Literal[5, 9] = 9
    uav: UavFile = UavFile()
    depots: Literal["corners"] | list[Cell] = "corners"
    devices: DevicesFile = DevicesFile()
    aoi_max: int = Field(30, ge=1, le=1_000_000)
    energy: EnergyFile = EnergyFile()
    rotor: RotorFile = RotorFile()
    radio: RadioFile = RadioFile()
    penalty_z: float = Field(5.0, ge=0)
