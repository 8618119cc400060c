"""DRL at scale: memory-sized buffers, the refusal of an instance over the memory limit, plans
within the limit on a large instance, and the warning about devices no UAV can serve."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from aoibench.problem import parse_instance
from aoibench.problem.geometry import cover_geometry
from aoibench.problem.reach import UNREACHABLE, cover_distance_from, unreachable_devices

CMD = [sys.executable, "-m", "aoibench"]


def spread(n: int, uavs: int, devices: int, horizon: int, *, battery: int = 200,
           name: str | None = None) -> dict:
    """A generated-style instance whose depots are spread over the grid (one per UAV)."""
    k = int(np.ceil(np.sqrt(uavs)))
    pts = np.linspace(0, n - 1, k + 2)[1:-1].round().astype(int)
    depots = [[int(i), int(j)] for i in pts for j in pts][:uavs]
    return {"name": name or f"spread-{n}x{n}-u{uavs}-d{devices}-t{horizon}",
            "grid": {"size": n, "cell_m": 100}, "horizon": horizon, "directions": 9,
            "uav": {"count": uavs, "start_depots": list(range(uavs))}, "depots": depots,
            "devices": {"count": devices, "seed": 0, "coverage_radius_m": 250.0},
            "energy": {"battery_j": 50.0 * battery, "quanta": battery}}


OVERSIZE = spread(201, 16, 5000, 600, name="oversize")


# -- sizing and the memory refusal ------------------------------------------------------------


def test_replay_and_rollout_fit_their_budgets():
    from aoibench.drl.dqn import DqnConfig
    from aoibench.drl.memory import ppo_sample_bytes as sample_bytes
    from aoibench.drl.ppo import PpoConfig

    big = parse_instance(spread(101, 16, 500, 600), default_name="big")
    q = DqnConfig().resolve(big)
    assert q.buffer_size * 8 * q.obs_dim(big) <= q.replay_mb * 2**20
    p = PpoConfig().resolve(big)
    assert p.num_envs * p.num_steps * sample_bytes(big, p) <= p.rollout_mb * 2**20
    assert p.num_steps < big.horizon
    # a small instance keeps the unshortened defaults: 64 copies x one whole episode
    small = parse_instance(spread(11, 2, 10, 60), default_name="small")
    s = PpoConfig().resolve(small)
    assert (s.num_envs, s.num_steps) == (64, 60)
    # given sizes are kept (the estimate refuses them if they do not fit)
    g = PpoConfig(num_envs=8, num_steps=600).resolve(big)
    assert (g.num_envs, g.num_steps) == (8, 600)


@pytest.mark.parametrize("solver", ["dqn", "ppo"])
def test_an_instance_over_the_memory_limit_is_refused_in_milliseconds(solver):
    from aoibench.solvers.registry import make_solver

    inst = parse_instance(OVERSIZE, default_name="oversize")
    t0 = time.perf_counter()
    why = make_solver(solver).applicable(inst)
    assert time.perf_counter() - t0 < 1.0  # from the sizes: no table is built
    assert why is not None and "needs ~" in why and "GB" in why
    assert "over the 8 GB cell memory limit" in why and "201x201" in why and "5000 devices" in why
    # a large instance that fits is not refused
    assert make_solver(solver).applicable(parse_instance(spread(101, 16, 500, 600),
                                                         default_name="b")) is None


def test_the_cell_limit_comes_from_the_cell(monkeypatch):
    from aoibench.solvers.registry import make_solver

    inst = parse_instance(OVERSIZE, default_name="oversize")
    monkeypatch.setenv("AOIBENCH_CELL_MEMORY_MB", "0")  # --memory-limit 0: no limit, no refusal
    assert make_solver("dqn").applicable(inst) is None
    monkeypatch.setenv("AOIBENCH_CELL_MEMORY_MB", "4096")
    assert "over the 4 GB cell memory limit" in make_solver("dqn").applicable(inst)


def test_a_run_records_n_a_for_an_oversize_instance(tmp_path):
    from aoibench.harness.cells import load_sources, plan_cells
    from aoibench.harness.runner import not_applicable

    p = tmp_path / "oversize.yaml"
    p.write_text(yaml.safe_dump(OVERSIZE))
    cells = plan_cells(load_sources([p]), ["dqn", "ppo"], seeds=1, time_limit_s=10.0,
                       options={})
    for cell in cells:
        row = not_applicable(cell, 8192)
        assert row is not None and row.status == "n/a", cell.solver
        assert "over the 8 GB cell memory limit" in row.message


def test_solve_exits_2_for_an_oversize_instance(tmp_path):
    p = tmp_path / "oversize.yaml"
    p.write_text(yaml.safe_dump(OVERSIZE))
    r = subprocess.run([*CMD, "solve", str(p), "-s", "ppo", "--time-limit", "5"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "needs ~" in r.stderr and "over the 8 GB cell memory limit" in r.stderr


# -- plans within the limit --------------------------------------------------------------------


def test_plan_until_hovers_from_the_deadline():
    from aoibench.drl.training import plan_of, plan_until
    from aoibench.problem import evaluate, make_plan

    inst = parse_instance(spread(11, 2, 6, 30), default_name="small")

    def policy(state):
        return np.full((state.batch, inst.n_uav), 3), np.zeros((state.batch, inst.n_uav),
                                                               dtype=np.int64)

    m, w, cut = plan_until(inst, policy, None)
    assert cut is None
    m0, w0 = plan_of(inst, policy)
    assert np.array_equal(m, m0) and np.array_equal(w, w0)
    m, w, cut = plan_until(inst, policy, time.perf_counter() - 1.0)  # already past
    assert cut == 1 and not m.any()  # hover throughout, a valid plan
    evaluate(inst, make_plan(inst, "t", m, w))


#: The O(C * D) geometry of the DRL features (branch `scale`); without it the PPO's
#: observer tables of a 61x61 grid would need [C, C, D] arrays (16 GB).
linear_geometry = pytest.mark.skipif(
    not hasattr(__import__("aoibench.problem.geometry", fromlist=["x"]),
                "nearest_cover_straight"),
    reason="needs the O(C * D) geometry of the DRL features (aoibench.problem.geometry)")


# Slow (10 s each): the fast tier keeps the refusals and budgets above and the cut at the
# deadline (test_plan_until_hovers_from_the_deadline; tests/test_ppo.py's 3 s limit).
@pytest.mark.slow
@linear_geometry
@pytest.mark.parametrize("solver", ["dqn", "ppo"])
def test_a_large_instance_gets_a_plan_within_the_limit(tmp_path, solver):
    """61x61 / 8 UAVs / 150 devices / T=200 with 10 s, in a cell process under the 8 GB limit:
    a plan (trained a little, or the untrained one with status timeout), never `overtime` or
    `killed`, returned about when the limit ends (not a timing benchmark: the slack is wide)."""
    from aoibench.harness.cells import load_sources, plan_cells
    from aoibench.harness.isolate import run_isolated
    from aoibench.solvers.base import PLAN_STATUSES

    p = tmp_path / "large.yaml"
    p.write_text(yaml.safe_dump(spread(61, 8, 150, 200, name="large")))
    (cell,) = plan_cells(load_sources([p]), [solver], seeds=1, time_limit_s=10.0, options={})
    row = run_isolated(cell.to_json(), memory_mb=8192, grace_s=10.0)
    assert row["status"] in PLAN_STATUSES, row.get("message")
    assert row["plan"] and row["wall_s"] <= 10.0 + 4.0, row["wall_s"]
    if row["status"] == "timeout":
        assert row["message"].startswith("time limit:")


# -- devices no UAV can serve -----------------------------------------------------------------


def test_cover_distance_from_matches_cover_geometry():
    inst = parse_instance(spread(21, 3, 12, 40), default_name="g")
    cells = np.arange(inst.n_cells)
    got = cover_distance_from(inst, cells)
    want = cover_geometry(inst).dist
    covered = inst.tables.cover.any(axis=0)
    assert np.array_equal(got[:, covered], want[:, covered])
    assert (got[:, ~covered] == UNREACHABLE).all()


@pytest.mark.slow  # the fast tier: `solve` refusing an oversize instance (above)
def test_validate_warns_about_a_device_no_uav_can_reach(tmp_path):
    # One depot in a corner of a 61x61 grid (6 km) with 100 quanta: ~16 moves out and back.
    doc = spread(61, 1, 20, 200, battery=100, name="far")
    doc["depots"] = [[0, 0]]
    inst = parse_instance(doc, default_name="far")
    far = unreachable_devices(inst)
    assert far and all("unreachable" in why for _, why in far)
    p = tmp_path / "far.yaml"
    p.write_text(yaml.safe_dump(doc))
    r = subprocess.run([*CMD, "validate", str(p)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("warning:")]
    assert len(lines) == len(far) and "battery 100" in lines[0]
    # spread depots with the default battery reach every device: no warning
    assert unreachable_devices(parse_instance(spread(61, 8, 150, 200), default_name="ok")) == []
