"""An independent oracle for the simulator: docs/problem.md §4 and 5 as plain, scalar Python.

`reference_scores` below is written from docs/problem.md alone (one loop per slot, one per UAV,
no numpy, no `inst.tables`); it reuses only the physics formulas of `aoibench.problem.physics`
(rotor power, relay energy). Everything else — costs, `home`, `c_fly`, `reserve`, coverage,
return moves, landing, clipping, delivery, AoI and the scores — is recomputed here and compared
field by field with `aoibench.problem.evaluate` on random small instances and random plans.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aoibench.problem import (
    FLYING,
    LANDED,
    RETURNING,
    evaluate,
    make_plan,
    parse_instance,
    simulate_batch,
)
from aoibench.problem.physics import relay_energy_j, rotor_power_w

# ---------------------------------------------------------------------------------------------
# The reference model (docs/problem.md §1-5)

# docs/problem.md §2: 0 hover, 1 N(+y), 2 S(-y), 3 E(+x), 4 W(-x), 5 NE, 6 NW, 7 SE, 8 SW; (di, dj)
REF_DELTAS = [(0, 0), (0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (-1, 1), (1, -1), (-1, -1)]
TOL = 1e-9  # docs/problem.md §3: ceil tolerance and coverage tolerance

FLY, RET, LAND = "flying", "returning", "landed"


def ref_ceil(x: float) -> int:
    """ceil with a tolerance of 1e-9 below the integer (docs/problem.md §3)."""
    return int(math.ceil(x - TOL))


def ref_centre(inst, cell):
    i, j = cell
    half = (inst.n - 1) / 2.0
    return ((i - half) * inst.cell_m, (j - half) * inst.cell_m)


def ref_dist_moves(inst, a, b) -> int:
    di, dj = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(di, dj) if inst.directions == 9 else di + dj


def ref_home(inst, cell) -> int:
    return min(ref_dist_moves(inst, cell, dep) for dep in inst.depots)


def ref_apply_move(inst, cell, v):
    """(next cell, clipped): a move that would leave the grid keeps the UAV where it is."""
    di, dj = REF_DELTAS[v]
    ni, nj = cell[0] + di, cell[1] + dj
    if 0 <= ni < inst.n and 0 <= nj < inst.n:
        return (ni, nj), False
    return cell, True


def ref_relay_quanta(inst, cell) -> float:
    x, y = ref_centre(inst, cell)
    return inst.quanta / inst.battery_j * relay_energy_j(x, y, inst.altitude_m, inst.radio)


def ref_e_fly(inst, speed) -> float:
    return inst.quanta / inst.battery_j * rotor_power_w(speed, inst.rotor)


def ref_cost(inst, cell, moved: bool, scheduled: bool) -> int:
    """Eq. (5): ceil(e_F(V) + [w != 0] e_R), V = speed if the UAV changed cell, else 0."""
    e = ref_e_fly(inst, inst.speed_mps if moved else 0.0)
    if scheduled:
        e += ref_relay_quanta(inst, cell)
    return ref_ceil(e)


def ref_c_fly(inst) -> int:
    """ceil(e_F(25) + e_R,max), e_R,max the relay energy at the cell farthest from the BS."""
    cells = [(i, j) for j in range(inst.n) for i in range(inst.n)]

    def r2(c):
        x, y = ref_centre(inst, c)
        return x * x + y * y

    far = max(cells, key=r2)
    return ref_ceil(ref_e_fly(inst, inst.speed_mps) + ref_relay_quanta(inst, far))


def ref_covers(inst, cell, d: int) -> bool:
    """Horizontal distance between cell centres <= R_d + 1e-9 (d 0-based)."""
    x1, y1 = ref_centre(inst, cell)
    x2, y2 = ref_centre(inst, inst.device_cells[d])
    return math.sqrt((x1 - x2) ** 2 + (y1 - y2) ** 2) <= inst.coverage_radius_m[d] + TOL


def ref_return_move(inst, cell) -> int:
    """The lowest-numbered move that brings home down by one."""
    h = ref_home(inst, cell)
    for v in range(1, inst.directions):
        nxt, clipped = ref_apply_move(inst, cell, v)
        if not clipped and ref_home(inst, nxt) == h - 1:
            return v
    raise AssertionError(f"no move lowers home from {cell}")  # cannot happen on a grid


def reference_scores(inst, moves, schedule) -> dict:
    """Simulate docs/problem.md §4 slot by slot and return the docs/problem.md §5 scores."""
    T, U, D = inst.horizon, inst.n_uav, inst.n_devices
    c_fly = ref_c_fly(inst)

    def reserve(cell):
        return ref_home(inst, cell) * c_fly

    pos = [inst.depots[inst.start_depots[u]] for u in range(U)]
    energy = [inst.quanta] * U
    mode = [FLY] * U
    pos_trace, mode_trace = [list(pos)], [list(mode)]  # p_u(t) and the mode, t = 1..T+1
    age = [1] * D  # A_d(1) = 1
    weighted_sum = 0.0
    aoi_trace, energy_trace = [], []
    overrides = out_of_cov = clipped_count = 0

    for t in range(T):
        # scores at A_d(t), t = 1..T
        weighted_sum += sum(inst.weights[d] * age[d] for d in range(D))
        aoi_trace.append(sum(age) / D if D else 0.0)

        delivered = [False] * D
        for u in range(U):
            if mode[u] == LAND:
                continue  # does nothing, spends nothing, delivers nothing
            c = pos[u]
            v, w = int(moves[t][u]), int(schedule[t][u])
            if mode[u] == RET and ref_home(inst, c) == 0:
                mode[u] = LAND  # a returning UAV on a depot at the start of a slot lands
                continue
            if mode[u] == FLY:
                nxt, clip = ref_apply_move(inst, c, v)
                cost = ref_cost(inst, c, moved=nxt != c, scheduled=w != 0)
                if energy[u] - cost < reserve(nxt):
                    mode[u] = RET
                    overrides += 1
                    if ref_home(inst, c) == 0:
                        mode[u] = LAND  # switches while on a depot: lands in that same slot
                        continue
            if mode[u] == RET:
                v = ref_return_move(inst, c)
                nxt, clip = ref_apply_move(inst, c, v)
                assert not clip
                cost = ref_cost(inst, c, moved=True, scheduled=w != 0)
            if clip:
                clipped_count += 1
            if w != 0:
                if ref_covers(inst, c, w - 1):
                    delivered[w - 1] = True
                else:
                    out_of_cov += 1
            energy[u] -= cost
            assert energy[u] >= 0
            pos[u] = nxt
        for d in range(D):
            age[d] = 1 if delivered[d] else min(inst.aoi_max, age[d] + 1)
        energy_trace.append(sum(energy) / U)
        pos_trace.append(list(pos))
        mode_trace.append(list(mode))

    weighted = weighted_sum / T
    theta = sum(inst.weights)
    return dict(
        weighted_aoi=weighted,
        mean_aoi=weighted / theta if theta else 0.0,
        final_energy=list(energy),
        mean_final_energy=sum(energy) / U,
        aoi_trace=aoi_trace,
        energy_trace=energy_trace,
        overrides=overrides,
        out_of_coverage=out_of_cov,
        clipped=clipped_count,
        pos_trace=pos_trace,
        mode_trace=mode_trace,
    )


# ---------------------------------------------------------------------------------------------
# Comparison

FIELDS = (
    "weighted_aoi",
    "mean_aoi",
    "final_energy",
    "mean_final_energy",
    "aoi_trace",
    "energy_trace",
    "overrides",
    "out_of_coverage",
    "clipped",
)


def _close(a, b) -> bool:
    return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-9)


def assert_same(inst, moves, schedule, ref: dict | None = None) -> dict:
    plan = make_plan(inst, "ref", np.asarray(moves), np.asarray(schedule))
    got = evaluate(inst, plan)
    ref = reference_scores(inst, moves, schedule) if ref is None else ref
    for name in FIELDS:
        a, b = getattr(got, name), ref[name]
        if isinstance(b, list):
            assert len(a) == len(b), (name, a, b)
            assert all(_close(x, y) for x, y in zip(a, b, strict=True)), (name, a, b)
        else:
            assert _close(a, b), (name, a, b)
    return ref


# ---------------------------------------------------------------------------------------------
# Random instances and plans

P0 = rotor_power_w(0.0, parse_instance({}).rotor)  # hover power with the default rotor


@st.composite
def cases(draw):
    n = draw(st.integers(1, 6))
    dirs = draw(st.sampled_from([5, 9]))
    u = draw(st.integers(1, 3))
    t = draw(st.integers(1, 30))
    cell_m = draw(st.sampled_from([100.0, 100.0, 50.0, 37.5, 250.0]))
    all_cells = [[i, j] for j in range(n) for i in range(n)]
    data: dict = {"name": "ref", "grid": {"size": n, "cell_m": cell_m}, "horizon": t}
    data["directions"] = dirs

    # depots
    if draw(st.booleans()):
        depots = [
            tuple(c)
            for c in dict.fromkeys(map(tuple, [[0, 0], [n - 1, 0], [0, n - 1], [n - 1, n - 1]]))
        ]
    else:
        k = draw(st.integers(1, min(4, n * n)))
        depots = draw(st.permutations(all_cells))[:k]
        data["depots"] = depots
        depots = [tuple(c) for c in depots]
    uav: dict = {"count": u}
    if draw(st.integers(0, 3)) == 0:  # other speeds and altitudes (V = speed_mps in Eq. (5))
        uav["speed_mps"] = draw(st.sampled_from([10.0, 25.0, 40.0]))
        uav["altitude_m"] = draw(st.sampled_from([50.0, 100.0, 300.0]))
    if draw(st.booleans()):
        uav["start_depots"] = [draw(st.integers(0, len(depots) - 1)) for _ in range(u)]
    data["uav"] = uav

    # devices
    devices: dict = {}
    non_depot = [c for c in all_cells if tuple(c) not in depots]
    if draw(st.booleans()):
        d = draw(st.integers(0, min(4, n * n)))
        devices["cells"] = draw(st.permutations(all_cells))[:d]
    else:
        d = draw(st.integers(0, min(4, len(non_depot))))
        devices["count"] = d
        devices["seed"] = draw(st.integers(0, 10_000))
    if d and draw(st.booleans()):
        devices["weights"] = [draw(st.sampled_from([0.25, 1.0, 1.5, 3.0])) for _ in range(d)]
    else:
        devices["weights"] = draw(st.sampled_from([1.0, 2.5]))
    # radii near cell distances: k * cell_m * sqrt(m), exactly or just off
    near = (
        [0.0]
        + [
            cell_m * math.sqrt(a * a + b * b) + off
            for a, b in [(1, 0), (1, 1), (2, 0), (2, 1), (2, 2), (3, 1)]
            for off in (0.0, -1e-7, 1e-7, -1.0)
        ]
        + [5000.0]
    )
    noisy = draw(st.integers(0, 3)) == 0
    radius_kind = draw(st.integers(0, 2))
    if noisy or radius_kind == 0:
        devices["coverage_radius_m"] = draw(st.sampled_from(near))
    elif radius_kind == 1 and d:
        devices["coverage_radius_m"] = [draw(st.sampled_from(near)) for _ in range(d)]
    else:  # radius from the radio model via the transmit power
        devices["tx_power_w"] = draw(st.sampled_from([0.003, 1e-5, 3e-6, 1e-7]))
    data["devices"] = devices
    if noisy:
        data["radio"] = {"noise_dbm": draw(st.sampled_from([-40.0, -45.0, -50.0, -60.0]))}

    # battery
    quanta = draw(st.integers(1, 60))
    kind = draw(st.integers(0, 3))
    if kind <= 1:
        battery_j = 50.0 * quanta  # costs 3 / 5
    elif kind == 2:
        battery_j = draw(st.sampled_from([10.0, 30.0, 100.0, 777.0, 2000.0, 20000.0]))
    else:  # hover cost exactly an integer up to rounding: exercises the ceil tolerance
        battery_j = P0 * quanta / draw(st.integers(1, 8))
    data["energy"] = {"battery_j": battery_j, "quanta": quanta}
    if draw(st.booleans()):
        data["aoi_max"] = draw(st.integers(1, 6))

    inst = parse_instance(data)
    dd = inst.n_devices
    if draw(st.booleans()):  # uniform random moves
        moves = draw(
            st.lists(
                st.lists(st.integers(0, dirs - 1), min_size=u, max_size=u), min_size=t, max_size=t
            )
        )
    else:  # each UAV mostly keeps one heading, so it gets far from its depot and must return
        prefs = [draw(st.integers(1, dirs - 1)) for _ in range(u)]
        moves = [
            [draw(st.sampled_from([prefs[k]] * 4 + list(range(dirs)))) for k in range(u)]
            for _ in range(t)
        ]
    sched = draw(
        st.lists(st.lists(st.integers(0, dd), min_size=u, max_size=u), min_size=t, max_size=t)
    )
    return inst, moves, sched


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_simulator_matches_reference(case):
    """The fast tier's 50 cases; the slow tier's copy below draws 200."""
    inst, moves, sched = case
    assert_same(inst, moves, sched)


@pytest.mark.slow
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_simulator_matches_reference_on_200_cases(case):
    inst, moves, sched = case
    assert_same(inst, moves, sched)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_positions_and_modes_match_reference(case):
    """Beyond the scores: the cell and mode of every UAV at every t = 1..T+1 (a return path that
    differs only in its cells can leave every score unchanged). The fast tier's 30 cases; the
    slow tier's copy below draws 100."""
    _same_positions_and_modes(*case)


@pytest.mark.slow
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_positions_and_modes_match_reference_on_100_cases(case):
    _same_positions_and_modes(*case)


def _same_positions_and_modes(inst, moves, sched) -> None:
    traj = simulate_batch(inst, np.asarray(moves)[None], np.asarray(sched)[None])
    ref = reference_scores(inst, moves, sched)
    want_pos = [[inst.cell_index(c) for c in row] for row in ref["pos_trace"]]
    assert traj.pos[0].tolist() == want_pos
    code = {FLY: FLYING, RET: RETURNING, LAND: LANDED}
    assert traj.mode[0].tolist() == [[code[m] for m in row] for row in ref["mode_trace"]]


# ---------------------------------------------------------------------------------------------
# Hand-written scenarios (expected values derived by hand from docs/problem.md)


def _inst(**data):
    return parse_instance({"name": "hand", **data})


def test_one_cell_grid_lands_at_once():
    # 1x1 grid, one depot; a slot costs 3 or 5 quanta but the battery holds 3:
    # the UAV switches to returning on its depot and lands in slot 1, spending nothing.
    inst = _inst(
        grid={"size": 1},
        horizon=4,
        devices={"cells": [[0, 0]], "coverage_radius_m": 0},
        energy={"battery_j": 150.0, "quanta": 3},
    )
    moves, sched = [[3]] * 4, [[1]] * 4
    ref = assert_same(inst, moves, sched)
    assert ref["overrides"] == 1 and ref["clipped"] == 0 and ref["out_of_coverage"] == 0
    assert ref["final_energy"] == [3]
    assert ref["aoi_trace"] == [1.0, 2.0, 3.0, 4.0]  # landed: never delivers


def test_runs_to_far_depot_clips_then_lands():
    # 5x5, 9 dirs, battery 20, fly 3 / hover 5 / c_fly 3; always E along row 0.
    inst = _inst(
        grid={"size": 5},
        horizon=10,
        devices={"count": 0},
        energy={"battery_j": 1000.0, "quanta": 20},
    )
    ref = assert_same(inst, [[3]] * 10, [[0]] * 10)
    # (1,0) 17, (2,0) 14, (3,0) 11, depot (4,0) 8, clipped hover 3, then 3-5 < 0 on a depot: land
    assert ref["energy_trace"] == [17, 14, 11, 8, 3, 3, 3, 3, 3, 3]
    assert ref["clipped"] == 1 and ref["overrides"] == 1


def test_returning_takes_lowest_numbered_move_and_schedule_counts():
    # 5x5, 9 dirs, battery 12; NE, NE, then hover at the centre (2,2) where all four corners are
    # 2 moves away. Hover would leave 6-5 = 1 < reserve 6: switch. The lowest-numbered move that
    # lowers home is NE (5) towards (4,4), although depot 0 (0,0) is the tie-broken nearest one.
    inst = _inst(
        grid={"size": 5},
        horizon=6,
        devices={"cells": [[3, 3]], "coverage_radius_m": 0},
        energy={"battery_j": 600.0, "quanta": 12},
    )
    moves = [[5], [5], [0], [0], [0], [0]]
    sched = [[1]] * 6
    ref = assert_same(inst, moves, sched)
    assert ref["energy_trace"] == [9, 6, 3, 0, 0, 0]
    assert ref["overrides"] == 1
    # out of coverage from (0,0), (1,1), (2,2); delivered from (3,3) in slot 4 while returning;
    # slot 5 it lands on (4,4) and schedules nothing that counts.
    assert ref["out_of_coverage"] == 3
    assert ref["aoi_trace"] == [1, 2, 3, 4, 1, 2]
    assert ref["weighted_aoi"] == pytest.approx(13 / 6)


def test_returning_five_directions_custom_depot():
    # 4x4, 5 dirs, one depot at (1,1); battery 14; E, E, then N would leave 5 < reserve(3,2) = 9.
    inst = _inst(
        grid={"size": 4},
        horizon=6,
        directions=5,
        depots=[[1, 1]],
        devices={"count": 0},
        energy={"battery_j": 700.0, "quanta": 14},
    )
    moves = [[3], [3], [1], [1], [1], [1]]
    ref = assert_same(inst, moves, [[0]] * 6)
    # returning from (3,1): W to (2,1), W to the depot (1,1), lands in slot 5
    assert ref["energy_trace"] == [11, 8, 5, 2, 2, 2]
    assert ref["overrides"] == 1 and ref["clipped"] == 0


def test_two_uavs_same_device_one_delivery_each_pays_relay():
    # 3x3, noisy radio (sigma^2 = -40 dBm): e_R = 6.2e-5 (7225 + x^2 + y^2) quanta, so
    # c_fly = ceil(2.2573 + 1.688) = 4. Device at the centre, radius 100.
    inst = _inst(
        grid={"size": 3},
        horizon=3,
        uav={"count": 2, "start_depots": [0, 3]},
        devices={"cells": [[1, 1]], "coverage_radius_m": 100.0},
        radio={"noise_dbm": -40.0},
        energy={"battery_j": 2000.0, "quanta": 40},
    )
    moves = [[5, 2], [0, 4], [0, 0]]
    sched = [[1, 1], [1, 1], [0, 0]]
    ref = assert_same(inst, moves, sched)
    # slot 1: both at corners (141 m > 100 m): out of coverage, each pays ceil(3.945) = 4
    # slot 2: UAV 1 hovers over the device: ceil(4.396 + 0.448) = 5; UAV 2 flies from (2,1)
    #         (100 m away, covered): ceil(2.257 + 1.068) = 4; one delivery
    # slot 3: both hover without scheduling: 5 each
    assert ref["final_energy"] == [26, 27]
    assert ref["energy_trace"] == [36.0, 31.5, 26.5]
    assert ref["out_of_coverage"] == 2
    assert ref["aoi_trace"] == [1, 2, 1]
    assert ref["overrides"] == 0


def test_two_uavs_land_on_different_depots():
    # 3x3, 5 dirs, corner depots; UAVs start at depots 0 and 3 with 8 quanta: one fly (3) is
    # allowed, then hovering (5) would leave 0 < reserve 3 on the edge cells: both return to a
    # depot (lowest-numbered move) and land in the slot after.
    inst = _inst(
        grid={"size": 3},
        horizon=5,
        directions=5,
        uav={"count": 2, "start_depots": [0, 3]},
        devices={"count": 0},
        energy={"battery_j": 400.0, "quanta": 8},
    )
    moves = [[3, 4], [0, 0], [0, 0], [0, 0], [0, 0]]
    ref = assert_same(inst, moves, [[0, 0]] * 5)
    # UAV 1: (0,0)->(1,0) [5], return: 1 N -> (1,1) home 2 no, 2 S clipped, 3 E -> (2,0) yes [2]
    # UAV 2: (2,2)->(1,2) [5], return: 1 N clipped, 2 S -> (1,1) no, 3 E -> (2,2) yes [2]
    assert ref["final_energy"] == [2, 2]
    assert ref["overrides"] == 2
    assert ref["energy_trace"] == [5, 2, 2, 2, 2]


def test_ceil_tolerance_below_the_integer():
    # battery_j chosen so that hover = (5 / battery_j) * P(0) = 3.0000000000000004 quanta:
    # ceil with the 1e-9 tolerance charges 3, not 4.
    battery_j = P0 * 5 / 3
    inst = _inst(
        grid={"size": 3},
        horizon=2,
        devices={"count": 0},
        energy={"battery_j": battery_j, "quanta": 5},
    )
    assert 5 / battery_j * P0 > 3.0  # the float really is above the integer
    ref = assert_same(inst, [[0], [0]], [[0], [0]])
    assert ref["energy_trace"] == [2, 2] and ref["overrides"] == 1  # 2 - 3 < 0: lands on slot 2


def test_returning_uav_schedules_and_pays_relay_at_its_cell_before_the_move():
    # 3x3, noisy radio: relay 0.448 quanta at the centre, 1.688 at a corner; c_fly = 4.
    # Fly NE to the centre (3), hover there scheduling the device below (ceil(4.396 + 0.448) = 5)
    # until 7 - 5 < reserve 4: switch; the return move NE (5) pays ceil(2.257 + 0.448) = 3 from
    # the centre (not the corner it flies to) and still delivers from the centre.
    inst = _inst(
        grid={"size": 3},
        horizon=10,
        radio={"noise_dbm": -40.0},
        devices={"cells": [[1, 1]], "coverage_radius_m": 0.0},
        energy={"battery_j": 2000.0, "quanta": 40},
    )
    moves = [[5]] + [[0]] * 9
    sched = [[0]] + [[1]] * 9
    ref = assert_same(inst, moves, sched)
    assert ref["energy_trace"] == [37, 32, 27, 22, 17, 12, 7, 4, 4, 4]
    assert ref["aoi_trace"] == [1, 2, 1, 1, 1, 1, 1, 1, 1, 2]
    assert ref["overrides"] == 1 and ref["out_of_coverage"] == 0
