"""The PPO: masking, GAE, seeding, the solver's budget, trace, options and checkpoints."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import torch

from aoibench.drl.buffers import Rollout
from aoibench.drl.checkpoint import load_model_checkpoint
from aoibench.drl.env import VecUAVEnv, move_masks
from aoibench.drl.features import observer
from aoibench.drl.losses import gae, masked_log_probs, sample
from aoibench.drl.ppo import (
    OPTION_TYPES,
    PpoConfig,
    build_agent,
    collect,
    policy_mask,
    train,
)
from aoibench.problem import (
    InputError,
    evaluate,
    initial_state,
    load_instance,
    parse_instance,
)
from aoibench.problem.anytime import check_trace
from aoibench.solvers.ppo import FORMAT, Ppo
from aoibench.solvers.registry import make_solver
from aoibench.solvers.testing import check_solver
from tests.conftest import ROOT


@pytest.fixture(scope="module", autouse=True)
def _adam_imported() -> None:
    """The first Adam of a process imports torch._dynamo (seconds, tens of seconds on a loaded
    machine); the solver counts that against its budget, but a 3 s budget cannot absorb it, so
    the test process pays it here, as any process that has trained before has (in a fixture,
    not at import: a worker that never runs these tests does not pay it when collecting)."""
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])


TINY = {"num_envs": 8, "hidden": [16, 16], "total_steps": 8 * 12 * 3, "eval_every": 1}


def inst_of(uavs: int = 1, devices: int = 3, directions: int = 9, name: str = "ppo-test"):
    return parse_instance({
        "name": f"{name}-u{uavs}", "grid": {"size": 5}, "horizon": 12, "directions": directions,
        "uav": {"count": uavs}, "devices": {"count": devices, "seed": 2,
                                           "coverage_radius_m": 150},
        "energy": {"quanta": 40},
    })


@pytest.fixture(autouse=True)
def _cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("AOIBENCH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_option_types_cover_every_field() -> None:
    assert set(OPTION_TYPES) == {f.name for f in fields(PpoConfig)}


@pytest.mark.parametrize("schedule", ["rule", "learned"])
def test_masked_actions_are_never_sampled(schedule: str) -> None:
    inst = inst_of(uavs=2)
    cfg = PpoConfig(schedule=schedule, hidden=(16,)).resolve(inst)
    agent = build_agent(inst, cfg)
    sizes = cfg.action_sizes(inst)
    # Push the logits of every action far up, so an unmasked sampler would pick masked ones.
    with torch.no_grad():
        agent.actor[-1].bias.fill_(50.0)
        agent.actor[-1].bias[0] = -50.0
    state = initial_state(inst, 64)  # both UAVs in their depot corners: some moves leave the grid
    mask = policy_mask(inst, cfg, state)
    assert not mask.all()
    assert np.array_equal(mask[:, : inst.directions], move_masks(inst, state)[:, 0])
    logits = agent.logits(torch.as_tensor(observer(inst, cfg.observation)(state)))
    logp = masked_log_probs(logits, torch.as_tensor(mask), sizes)
    rng = np.random.default_rng(0)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    for a in [sample(logp, None)] + [sample(logp, rng) for _ in range(50)]:
        for k in range(len(sizes)):
            assert mask[np.arange(64), offsets[k] + a[:, k]].all()
    for p, m in zip(logp, np.split(mask, offsets[1:-1], axis=1), strict=True):
        assert torch.all(p[torch.as_tensor(~m)] == -torch.inf)


def test_rollout_actions_respect_their_masks() -> None:
    inst = inst_of(directions=5)
    cfg = PpoConfig(schedule="learned", num_envs=16, hidden=(8,)).resolve(inst)
    env = VecUAVEnv(inst, cfg.num_envs)
    env.reset(seed=0)
    ro = collect(env, build_agent(inst, cfg), cfg, np.random.default_rng(0),
                 observer(inst, cfg.observation), np.zeros(16), [])
    sizes = cfg.action_sizes(inst)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    assert ro.obs.shape == (inst.horizon, 16, cfg.obs_dim(inst))
    for k in range(len(sizes)):
        chosen = np.take_along_axis(ro.mask, (offsets[k] + ro.act[:, :, k])[..., None], axis=2)
        assert chosen.all()
    assert ro.done[-1].all() and not ro.done[:-1].any()


def test_gae_matches_monte_carlo_returns_with_lambda_one() -> None:
    rng = np.random.default_rng(1)
    s, b = 6, 3
    ro = Rollout(np.zeros((s, b, 1), np.float32), np.zeros((s, b, 1), bool),
                 np.zeros((s, b, 1), np.int64), np.zeros((s, b), np.float32),
                 rng.normal(size=(s, b)).astype(np.float32),
                 rng.normal(size=(s, b)).astype(np.float32),
                 np.zeros((s, b), np.float32), np.zeros(b, np.float32))
    ro.done[2] = 1.0
    ro.done[-1] = 1.0
    _, ret = gae(ro.rew, ro.val, ro.last_val, 0.9, 1.0, ro.done)
    want = np.zeros((s, b))
    for t in reversed(range(s)):
        nxt = 0.0 if ro.done[t, 0] else want[t + 1]
        want[t] = ro.rew[t] + 0.9 * nxt
    np.testing.assert_allclose(ret, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("schedule", ["rule", "learned"])
def test_training_improves_weights_and_counts(schedule: str) -> None:
    inst = inst_of()
    cfg = PpoConfig.from_options({**TINY, "schedule": schedule})
    res = train(inst, cfg, seed=0)
    assert res.stats["complete"] and res.stats["env_steps"] == TINY["total_steps"]
    assert res.stats["updates"] == 3 * cfg.update_epochs * cfg.num_minibatches
    assert np.isfinite([r["entropy"] for r in res.curve[1:]]).all()
    assert res.stats["best_weighted_aoi"] == min(r["greedy_weighted_aoi"] for r in res.curve)


def test_a_short_training_learns_the_paper_instance() -> None:
    """A DRL run that learns, in the fast tier (a few seconds): PPO scheduling by its own policy
    (no rule to lean on) on the paper's fig. 3 instance, a fixed 20,000 environment steps: the
    greedy plan's weighted AoI ends below 0.7 of the untrained policy's (seed 0 ends at 0.31;
    seeds 0-4 at 0.25-0.62). The DQN's 200,000-step run against the random walk and
    greedy-max-age is in the slow tier (tests/test_dqn.py), which CI runs too."""
    inst = load_instance(ROOT / "instances" / "paper" / "fig3-9dir-u1-d5.yaml")
    res = train(inst, PpoConfig.from_options({"schedule": "learned", "total_steps": 20_000}),
                seed=0)
    assert res.stats["complete"] and res.stats["env_steps"] <= 20_000
    untrained = res.curve[0]["greedy_weighted_aoi"]
    assert res.stats["best_weighted_aoi"] <= 0.7 * untrained, (untrained, res.stats)


def test_same_seed_same_plan(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    inst = inst_of()
    plans = []
    for k in range(2):  # two caches: both plans come from training, not from a cache hit
        monkeypatch.setenv("AOIBENCH_CACHE", str(tmp_path / f"c{k}"))
        res = Ppo(**TINY, keep_best=False).solve(inst, seed=3, time_limit_s=60)
        assert res.meta["cached"] is False
        plans.append(res.plan)
    assert np.array_equal(plans[0].moves, plans[1].moves)
    assert np.array_equal(plans[0].schedule, plans[1].schedule)


@pytest.mark.slow  # the fast tier: PPO's share of its limit (tests/test_drl_shape.py)
def test_trace_is_well_formed_and_within_a_3s_limit() -> None:
    inst = parse_instance({"name": "ppo-3s", "grid": {"size": 3}, "horizon": 10,
                           "uav": {"count": 1}, "devices": {"count": 2, "seed": 0}})
    res = Ppo(num_envs=8, hidden=[16]).solve(inst, seed=0, time_limit_s=3.0)
    pts = check_trace(res.anytime)
    assert len(pts) >= 2
    assert pts[-1][0] <= 3.0
    assert pts[-1][1] == pytest.approx(evaluate(inst, res.plan).weighted_aoi)
    assert all(b[1] <= a[1] + 1e-9 for a, b in zip(pts[:-1], pts[1:-1], strict=False))
    assert res.meta["train_complete"] is False and res.meta["train_env_steps"] > 0


@pytest.mark.parametrize(("options", "key"), [
    ({"learning_rate": 0.1}, "learning_rate"),
    ({"lr": "fast"}, "lr"),
    ({"num_envs": 2.5}, "num_envs"),
    ({"keep_best": 1}, "keep_best"),
    ({"hidden": [16, 1.5]}, "hidden"),
    ({"schedule": "planner"}, "schedule"),
    ({"features": 3}, "features"),
    ({"num_envs": 0}, "num_envs"),
])
def test_bad_options_name_the_option(options: dict, key: str) -> None:
    with pytest.raises(InputError) as exc:
        make_solver("ppo", **options)
    assert exc.value.field == f"--option ppo.{key}"


def test_checkpoint_is_reused_and_refused_elsewhere(_cache: Path) -> None:
    inst = inst_of()
    first = Ppo(**TINY).solve(inst, seed=0, time_limit_s=60)
    again = Ppo(**TINY).solve(inst, seed=0, time_limit_s=60)
    assert first.meta["cached"] is False and again.meta["cached"] is True
    assert np.array_equal(first.plan.moves, again.plan.moves)
    assert again.anytime == first.anytime and len(again.anytime) >= 2  # the stored trace
    path = first.meta["checkpoint"]
    assert Path(path).parent == _cache
    cfg = PpoConfig.from_options(TINY).resolve(inst)
    with pytest.raises(InputError, match="instance"):
        load_model_checkpoint(path, fmt=FORMAT, inst=inst_of(devices=4, name="other"),
                              identity=cfg.identity())
    other = PpoConfig.from_options({**TINY, "lr": 0.01}).resolve(inst)
    with pytest.raises(InputError, match="lr"):
        load_model_checkpoint(path, fmt=FORMAT, inst=inst, identity=other.identity())
    with pytest.raises(InputError, match="not an aoibench-dqn"):
        load_model_checkpoint(path, fmt="aoibench-dqn/1", inst=inst)


def test_solver_conforms() -> None:
    assert check_solver(Ppo(**TINY), inst_of(uavs=2, directions=5)) is not None


@pytest.mark.parametrize("directions", [5, 9])
def test_offsets_lead_to_a_nearest_covering_cell(directions: int) -> None:
    from aoibench.drl.features import nearest_cover_offsets

    inst = inst_of(directions=directions)
    n, cover = inst.n, inst.tables.cover
    off = np.rint(nearest_cover_offsets(inst) * (n - 1)).astype(int)
    for c in range(n * n):
        for d in range(inst.n_devices):
            col, row = c % n + off[c, d, 0], c // n + off[c, d, 1]
            assert cover[row * n + col, d]
            if cover[c, d]:
                assert (off[c, d] == 0).all()


def test_random_starts_vary_cells_and_ages_only() -> None:
    from aoibench.drl.training import start_states

    inst = inst_of(uavs=2)
    base = initial_state(inst, 200)
    rnd = start_states(inst, 200, 0.5, np.random.default_rng(0))
    moved = (rnd.pos != base.pos).any(axis=1) | (rnd.age != base.age).any(axis=1)
    assert 0.3 < moved.mean() < 0.7
    assert np.array_equal(rnd.energy, base.energy) and rnd.t == 1
    assert rnd.age.min() >= 1 and rnd.age.max() <= inst.aoi_max
    assert start_states(inst, 5, 0.0, np.random.default_rng(0)).pos.tolist() == \
        base.pos[:5].tolist()


def test_a_rollout_past_its_deadline_is_cut_where_its_update_still_fits(monkeypatch) -> None:
    import aoibench.drl.ppo as ppo_mod
    import aoibench.drl.training as training_mod
    from aoibench.drl.ppo import MIN_CUT_STEPS, UPDATE_COST

    class Clock:  # one second per reading: the pace is one second a slot, whatever the machine
        def __init__(self) -> None:
            self.now = 0.0

        def perf_counter(self) -> float:
            self.now += 1.0
            return self.now

    inst = parse_instance({"name": "cut", "grid": {"size": 7}, "horizon": 80,
                           "devices": {"count": 4, "seed": 1}})
    cfg = PpoConfig(num_envs=16, hidden=(8,)).resolve(inst)
    agent = build_agent(inst, cfg)

    def run(deadline: float | None):
        clock = Clock()  # one clock for the rollout and its pacing (`training.rollout_pace`)
        monkeypatch.setattr(ppo_mod, "time", clock)
        monkeypatch.setattr(training_mod, "time", clock)
        env = VecUAVEnv(inst, cfg.num_envs)
        env.reset(seed=0)
        return collect(env, agent, cfg, np.random.default_rng(0), observer(inst, cfg.observation),
                       np.zeros(16), [], deadline)

    learn = cfg.update_epochs * UPDATE_COST  # seconds of update per collected slot
    s = inst.horizon
    assert run(None).rew.shape[0] == s
    assert run(1.0 + s * (1 + learn)).rew.shape[0] == s  # the whole rollout and update fit
    assert run(MIN_CUT_STEPS * learn) is None  # not even MIN_CUT_STEPS slots and their update
    # cut at the last slot t whose update still fits: t + 1 + learn * (t + 1) <= deadline
    deadline = 500.0
    cut = run(deadline)
    t = int((deadline - 1 - learn) // (1 + learn))
    assert cut is not None and MIN_CUT_STEPS <= cut.rew.shape[0] == t + 1 < s
    assert cut.obs.shape[0] == cut.act.shape[0] == cut.rew.shape[0]
    assert not cut.done.any() and np.abs(cut.last_val).sum() > 0  # bootstrapped by the critic
