"""Per-UAV geometry features (aoibench.drl.features) on a hand-checked 7x7 instance."""

from __future__ import annotations

import numpy as np
import pytest

from aoibench.drl.features import PER_DEVICE, geometry, uav_feature_dim, uav_features
from aoibench.problem import SimState, initial_state, parse_instance, step


def inst_of(directions: int):
    # Radius 100 m on 100 m cells: a device is covered from its cell and the 4 orthogonal ones.
    return parse_instance({
        "name": f"feat-{directions}", "grid": {"size": 7, "cell_m": 100}, "horizon": 10,
        "directions": directions, "uav": {"count": 2},
        "devices": {"cells": [[1, 1], [5, 3]], "weights": [1, 4], "coverage_radius_m": 100},
        "energy": {"quanta": 60},
    })


def state_at(inst, cells: list[tuple[int, int]], age: list[int]) -> SimState:
    s = initial_state(inst, 1)
    pos = np.array([[inst.cell_index(c) for c in cells]])
    return SimState(pos=pos, energy=s.energy, mode=s.mode, age=np.array([age]), t=4)


# From (3, 3) the nearest cell covering device A (1, 1): with 5 directions (Manhattan) (2, 1)
# and (1, 2) are 3 moves away, (2, 1) has the lower cell index; with 9 (Chebyshev) (1, 1),
# (2, 1) and (1, 2) are 2 moves away and (1, 1) has the lowest index.
@pytest.mark.parametrize(("directions", "dist_a", "off_a"), [(5, 3, [-1, -2]), (9, 2, [-2, -2])])
def test_distances_offsets_and_cover_by_hand(directions: int, dist_a: int, off_a: list) -> None:
    inst = inst_of(directions)
    st = state_at(inst, [(3, 3), (5, 3)], [3, 1])
    f = uav_features(inst, st)
    assert f.shape == (1, 2, uav_feature_dim(inst)) == (1, 2, PER_DEVICE * 2 + 7 + 2 + 2)
    dev = f[0, :, : PER_DEVICE * 2].reshape(2, 2, PER_DEVICE)  # [uav, device, feature]
    # covered flags are the instance's cover table at the UAV cells
    np.testing.assert_array_equal(dev[:, :, 2], inst.tables.cover[st.pos[0]])
    assert dev[0, :, 2].tolist() == [0, 0] and dev[1, :, 2].tolist() == [0, 1]
    # UAV 0 at (3, 3): device B (5, 3) nearest cover (4, 3), one move east.
    np.testing.assert_allclose(dev[0, :, 3], np.array([dist_a, 1]) / 6, rtol=1e-6)
    np.testing.assert_allclose(dev[0, 0, 4:6], np.array(off_a) / 6, rtol=1e-6)
    np.testing.assert_allclose(dev[0, 1, 4:6], np.array([1, 0]) / 6, rtol=1e-6)
    # UAV 1 over B: distance 0, offset 0
    np.testing.assert_allclose(dev[1, 1, 3:6], 0.0)
    # weights / max weight and the age feature (0 right after a delivery)
    np.testing.assert_allclose(dev[0, :, 1], [0.25, 1.0])
    assert dev[0, 1, 0] == 0.0 and 0 < dev[0, 0, 0] < 1
    own = f[0, :, PER_DEVICE * 2:]
    np.testing.assert_allclose(own[0, :2], [0.5, 0.5])  # x, y of (3, 3) / 6
    np.testing.assert_allclose(own[:, 6], 3 / 10)  # slot fraction (t - 1) / T
    np.testing.assert_allclose(own[0, 7:9], [2 / 6, 0.0])  # the other UAV: 2 east
    np.testing.assert_allclose(own[1, 7:9], [-2 / 6, 0.0])
    np.testing.assert_array_equal(own[:, 9:], np.eye(2))  # UAV ids


def test_geometry_agrees_with_brute_force() -> None:
    inst = inst_of(9)
    geo = geometry(inst)
    n = inst.n
    for c in range(inst.n_cells):
        for d in range(inst.n_devices):
            cells = np.flatnonzero(inst.tables.cover[:, d])
            dd = [max(abs(c % n - k % n), abs(c // n - k // n)) for k in cells]
            assert geo.dist[c, d] == min(dd)
            assert (geo.dist[c, d] == 0) == inst.tables.cover[c, d]


def test_batched_features_equal_one_copy_at_a_time() -> None:
    inst = inst_of(5)
    rng = np.random.default_rng(1)
    st = initial_state(inst, 6)
    for _ in range(4):
        st, _ = step(inst, st, rng.integers(0, 5, (6, 2)), rng.integers(0, 3, (6, 2)))
    batch = uav_features(inst, st)
    for b in range(6):
        one = SimState(pos=st.pos[b:b + 1], energy=st.energy[b:b + 1], mode=st.mode[b:b + 1],
                       age=st.age[b:b + 1], t=st.t)
        np.testing.assert_array_equal(uav_features(inst, one)[0], batch[b])
    assert batch.dtype == np.float32 and np.abs(batch).max() <= 1.0 + 1e-6
