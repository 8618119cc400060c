"""The Gymnasium environments over the simulator: API conformance, equality with the simulator,
masks, and the vectorised form."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from aoibench.drl.env import ENV_ID, UAVAoIEnv, VecUAVEnv, join_actions, split_actions
from aoibench.problem import load_instance, parse_instance, simulate_batch

ROOT = Path(__file__).resolve().parents[1]
PAPER_U1 = ROOT / "instances" / "paper" / "fig3-9dir-u1-d5.yaml"


def small(directions: int = 9, uavs: int = 2, devices: int = 3, horizon: int = 12):
    return parse_instance({
        "name": f"env-test-{directions}-{uavs}", "grid": {"size": 5}, "horizon": horizon,
        "directions": directions, "uav": {"count": uavs},
        "devices": {"count": devices, "seed": 3, "coverage_radius_m": 150},
        "energy": {"quanta": 40},
    })


@pytest.mark.parametrize("directions", [5, 9])
def test_check_env_passes(directions: int) -> None:
    check_env(UAVAoIEnv(small(directions)), skip_render_check=True)


def test_registered_id_makes_the_default_instance() -> None:
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.unwrapped.inst.n_uav == 1 and env.unwrapped.inst.horizon == 60
    env = gym.make(ENV_ID, instance=str(PAPER_U1))
    assert env.unwrapped.inst.name == load_instance(PAPER_U1).name


def test_episode_lasts_the_horizon_and_rewards_are_the_papers() -> None:
    inst = small(horizon=9)
    env = UAVAoIEnv(inst)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts, rewards = [], []
    for t in range(inst.horizon):
        a = rng.integers(0, env.action_space.nvec)
        _, r, term, trunc, info = env.step(a)
        acts.append(a)
        rewards.append(r)
        assert term == (t == inst.horizon - 1) and not trunc
    with pytest.raises(RuntimeError):
        env.step(acts[0])
    moves, sched = split_actions(inst, np.array(acts))
    traj = simulate_batch(inst, moves[None], sched[None])
    want = -(traj.weighted_age[0] + inst.penalty_z * traj.out_of_coverage[0].sum(axis=1))
    np.testing.assert_allclose(rewards, want)


def test_vector_env_equals_single_envs_and_the_simulator() -> None:
    inst = small(horizon=10)
    b = 6
    venv = VecUAVEnv(inst, num_envs=b)
    singles = [UAVAoIEnv(inst) for _ in range(b)]
    vobs, vinfo = venv.reset(seed=1)
    for k, e in enumerate(singles):
        o, i = e.reset(seed=k)
        np.testing.assert_array_equal(vobs[k], o)
    rng = np.random.default_rng(2)
    all_moves, all_sched = [], []
    for _ in range(inst.horizon):
        acts = rng.integers(0, venv.layout.nvec, size=(b, len(venv.layout.nvec)))
        vobs, vr, vterm, vtrunc, vinfo = venv.step(acts)
        m, s = split_actions(inst, acts)
        all_moves.append(m)
        all_sched.append(s)
        for k, e in enumerate(singles):
            o, r, term, _, info = e.step(acts[k])
            assert vr[k] == pytest.approx(r)
            assert vterm[k] == term
            if term:  # same-step autoreset: the last observation is in final_obs
                np.testing.assert_array_equal(vinfo["final_obs"][k], o)
                assert vinfo["_final_obs"][k]
            else:
                np.testing.assert_array_equal(vobs[k], o)
                flat = np.concatenate(info["action_mask"]).astype(bool)
                np.testing.assert_array_equal(vinfo["action_mask"][k], flat)
    # After the last slot the copies start again from the initial state.
    np.testing.assert_array_equal(vobs, venv.reset()[0])
    traj = simulate_batch(inst, np.stack(all_moves, 1), np.stack(all_sched, 1))
    assert traj.weighted_age.shape == (b, inst.horizon)


def test_join_and_split_are_inverse() -> None:
    inst = small(uavs=3)
    rng = np.random.default_rng(0)
    m = rng.integers(0, 9, size=(4, 3))
    s = rng.integers(0, 4, size=(4, 3))
    m2, s2 = split_actions(inst, join_actions(m, s))
    np.testing.assert_array_equal(m, m2)
    np.testing.assert_array_equal(s, s2)


@pytest.mark.parametrize("directions", [5, 9])
def test_masks_forbid_leaving_the_grid(directions: int) -> None:
    inst = small(directions, uavs=1)
    env = UAVAoIEnv(inst)
    _, info = env.reset()
    move_mask, sched_mask = info["action_mask"]
    assert move_mask.shape == (directions,) and sched_mask.shape == (inst.n_devices + 1,)
    assert sched_mask.all()  # every schedule is legal; out of coverage is penalised
    # UAV 0 starts on corner (0, 0): S, W (and SE, SW, NW with 9 directions) leave the grid.
    clipped = inst.tables.move_clipped[inst.tables.start_cell[0], :directions]
    np.testing.assert_array_equal(move_mask.astype(bool), ~clipped)
    assert move_mask[0] and move_mask[1] and move_mask[3]  # hover, N, E stay inside
    assert not move_mask[2] and not move_mask[4]
    assert env.action_space.nvec[0] == directions
    # Masked sampling never picks a border move.
    env.action_space.seed(0)
    for _ in range(50):
        a = env.action_space.sample(mask=info["action_mask"])
        assert move_mask[a[0]]


def test_observation_is_normalised_and_tracks_the_margin() -> None:
    inst = load_instance(PAPER_U1)
    env = UAVAoIEnv(inst)
    obs, _ = env.reset()
    assert obs.dtype == np.float32 and np.all(np.abs(obs) <= 1.0)
    # The margin starts at (e_max - reserve(depot)) / e_max = 1 and falls by 3/200 per flight.
    assert obs[2] == pytest.approx(1.0)
    obs, *_ = env.step(np.array([5, 0]))  # NE, no schedule: one cell closer to the centre
    tb = inst.tables
    cell = tb.move_next[tb.start_cell[0], 5]
    assert obs[2] == pytest.approx((200 - 3 - tb.reserve[cell]) / 200)
