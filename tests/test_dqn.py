"""The DQN: every option trains, heads agree with their definitions, seeding, checkpoints,
the factored / shared heads at hard-instance sizes, budget-true training with its anytime trace,
option validation, the rule schedule, the solver and the `train` command."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from aoibench.cli import app
from aoibench.drl.dqn import (
    PRESETS,
    DqnConfig,
    build_qnet,
    greedy_policy,
    load_checkpoint,
    load_net,
    save_checkpoint,
    train,
)
from aoibench.drl.features import rule_schedule
from aoibench.drl.nets import QFunction, joint_mask
from aoibench.drl.training import plan_of
from aoibench.problem import (
    InputError,
    evaluate,
    initial_state,
    load_instance,
    make_plan,
    parse_instance,
    step,
)
from aoibench.solvers.dqn import Dqn
from aoibench.solvers.testing import check_solver

ROOT = Path(__file__).resolve().parents[1]
HARD_U4 = ROOT / "instances" / "hard" / "hard-21x21-u4-d30-r250-9dir.yaml"

# A few hundred transitions: enough for some gradient steps, fast on 2 cores.
TINY = DqnConfig(total_steps=480, num_envs=8, learning_starts=64, batch_size=16,
                 target_update_every=5, eval_every=20, hidden=(16, 16))


def inst_of(uavs: int = 1, devices: int = 3, directions: int = 9, name: str = "dqn-test"):
    return parse_instance({
        "name": f"{name}-u{uavs}", "grid": {"size": 5}, "horizon": 12, "directions": directions,
        "uav": {"count": uavs}, "devices": {"count": devices, "seed": 2,
                                           "coverage_radius_m": 150},
        "energy": {"quanta": 40},
    })


def weights_changed(before: dict, after: dict) -> bool:
    return any(not torch.equal(before[k], after[k]) for k in before)


PAPER = replace(TINY, **PRESETS["paper"])
# Each switch on the paper's config, then each switch off the default one.
OPTIONS = [
    ({}, "joint"),
    ({"head": "factored"}, "factored"),
    ({"double": True}, "joint"),
    ({"dueling": True}, "joint"),
    ({"head": "factored", "dueling": True}, "factored"),
    ({"n_step": 3}, "joint"),
    ({"mask_target": True}, "joint"),
    ({"mask_uncovered": True}, "joint"),
    ({"schedule": "rule"}, "joint"),
    ({"obs": "geo", "head": "factored"}, "factored"),
    ({"obs": "geo", "schedule": "rule", "head": "shared"}, "shared"),
    ({"obs": "geo", "head": "shared", "dueling": True, "mask_battery": True}, "shared"),
]


# The fast tier: the paper's config with two UAVs (the factored and shared heads train in
# test_factored_head_... and test_shared_head_...); the slow tier: every option, 1 and 2 UAVs.
FAST_OPTIONS = (0,)


@pytest.mark.parametrize(("uavs", "options", "head"), [
    pytest.param(u, o, h, id=f"{u}-{','.join(o) or 'paper'}",
                 marks=() if u == 2 and k in FAST_OPTIONS else pytest.mark.slow)
    for u in (1, 2) for k, (o, h) in enumerate(OPTIONS)])
def test_each_option_trains(options: dict, head: str, uavs: int) -> None:
    inst = inst_of(uavs)
    # keep_best off: the returned weights are the trained ones (with it, the untrained net's
    # plan may be the best of such a short run and be kept).
    cfg = replace(PAPER, keep_best=False, **options)
    res = train(inst, cfg, seed=0)
    assert res.stats["updates"] > 0 and res.stats["complete"]
    assert res.stats["stopped_by"] == "steps"
    assert res.config.head == head
    assert np.isfinite([r["loss"] for r in res.curve[1:]]).all()
    with torch.random.fork_rng():
        torch.manual_seed(0)
        init = build_qnet(res.config, inst).state_dict()
    assert weights_changed(init, res.state_dict)
    net = load_net(inst, res.config, res.state_dict)
    moves, sched = plan_of(inst, greedy_policy(inst, net, res.config))
    score = evaluate(inst, make_plan(inst, "dqn", moves, sched))
    assert score.weighted_aoi == pytest.approx(res.curve[-1]["greedy_weighted_aoi"])


def test_table_ii_defaults_per_uav_count() -> None:
    paper = DqnConfig.from_options({"preset": "paper"})
    one = paper.resolve(inst_of(1))
    two = paper.resolve(inst_of(2))
    assert one.hidden == (64, 64) and one.batch_size == 64 and one.head == "joint"
    assert two.hidden == (64, 128, 256, 128, 128) and two.batch_size == 128
    assert two.head == "joint"
    assert (one.lr, one.gamma, one.eps_start, one.eps_decay) == (4e-4, 0.99, 1.0, 0.995)


def test_joint_mask_follows_ravel_order() -> None:
    nvec = [3, 2, 4]
    rng = np.random.default_rng(0)
    flat = rng.random((5, sum(nvec))) < 0.6
    jm = joint_mask(flat, nvec)
    for a in np.ndindex(*nvec):
        k = np.ravel_multi_index(a, nvec)
        want = flat[:, a[0]] & flat[:, 3 + a[1]] & flat[:, 5 + a[2]]
        np.testing.assert_array_equal(jm[:, k], want)


@pytest.mark.parametrize(("head", "schedule"), [("joint", "learned"), ("factored", "learned"),
                                               ("shared", "learned"), ("shared", "rule")])
def test_greedy_action_attains_the_masked_max(head: str, schedule: str) -> None:
    inst = inst_of(2)
    cfg = replace(TINY, head=head, schedule=schedule, obs="geo", dueling=True).resolve(inst)
    nvec = np.array(cfg.action_sizes(inst))
    qf = QFunction(cfg.head == "joint", cfg.action_sizes(inst))
    torch.manual_seed(0)
    q = build_qnet(cfg, inst)(torch.randn(7, cfg.obs_dim(inst)))
    mask = torch.as_tensor(np.random.default_rng(1).random((7, int(nvec.sum()))) < 0.7)
    offsets = np.concatenate([[0], np.cumsum(nvec)])
    mask[:, offsets[:-1]] = True  # hover / no schedule is always allowed
    a = qf.greedy(q, mask)
    for k in range(len(nvec)):  # greedy never picks a masked component
        assert mask[torch.arange(7), offsets[k] + a[:, k]].all()
    torch.testing.assert_close(qf.value_at(q, a), qf.best(q, mask))
    assert (qf.best(q, None) >= qf.best(q, mask) - 1e-6).all()


@pytest.mark.slow  # the fast tier: PPO's seeding (tests/test_ppo.py)
def test_same_seed_same_weights_other_seed_other_weights() -> None:
    inst = inst_of(1)
    a = train(inst, TINY, seed=3)
    b = train(inst, TINY, seed=3)
    c = train(inst, TINY, seed=4)
    assert not weights_changed(a.state_dict, b.state_dict)
    assert weights_changed(a.state_dict, c.state_dict)
    assert [r["greedy_weighted_aoi"] for r in a.curve] == [r["greedy_weighted_aoi"]
                                                          for r in b.curve]


def test_checkpoint_round_trip_and_refusals(tmp_path: Path) -> None:
    inst = inst_of(1)
    res = train(inst, TINY, seed=0)
    path = save_checkpoint(tmp_path / "m.pt", inst, res)
    ck = load_checkpoint(path, inst, TINY)
    assert ck.instance_hash == inst.hash and ck.config == res.config
    assert {"aoibench", "torch", "numpy"} <= set(ck.versions)
    assert not weights_changed(ck.state_dict, res.state_dict)
    other = inst_of(1, devices=4, name="other")
    with pytest.raises(InputError, match="trained on instance"):
        load_checkpoint(path, other, TINY)
    with pytest.raises(InputError, match=r"another DQN config \(.*double"):
        load_checkpoint(path, inst, replace(TINY, double=False))
    # Where and how fast it runs is not part of the identity.
    load_checkpoint(path, inst, replace(TINY, threads=2, device="cpu"))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable DQN checkpoint"):
        load_checkpoint(tmp_path / "junk.pt", inst)


def test_factored_head_runs_where_a_joint_head_cannot() -> None:
    inst = load_instance(HARD_U4)
    assert inst.n_uav == 4 and inst.n_devices == 30
    with pytest.raises(InputError, match="joint head"):
        DqnConfig(head="joint", schedule="learned").resolve(inst)
    assert "joint head" in Dqn(preset="paper", head="joint").applicable(inst)
    assert Dqn().applicable(inst) is None and Dqn(preset="paper").applicable(inst) is None
    cfg = replace(PAPER, hidden=(32,), total_steps=160, learning_starts=32, eval_every=10**6)
    res = train(inst, cfg, seed=0)
    assert res.config.head == "factored" and res.stats["updates"] > 0
    n_out = res.state_dict["adv.weight"].shape[0]
    assert n_out == 4 * (inst.directions + inst.n_devices + 1)


def test_shared_head_is_one_network_applied_per_uav() -> None:
    """The default head at 4 UAVs x 30 devices: one UAV's outputs (its moves), the same weights
    for every UAV, so permuting two UAVs' observation blocks permutes their utilities."""
    inst = load_instance(HARD_U4)
    cfg = DqnConfig(total_steps=160, num_envs=8, learning_starts=32, batch_size=16,
                    hidden=(32,), eval_every=10**6).resolve(inst)
    assert cfg.head == "shared" and cfg.schedule == "rule"
    res = train(inst, cfg, seed=0)
    assert res.state_dict["adv.weight"].shape[0] == inst.directions
    net = load_net(inst, res.config, res.state_dict)
    x = torch.randn(3, cfg.obs_dim(inst))
    blocks = x.reshape(3, 4, -1)
    swapped = blocks[:, [1, 0, 2, 3]].reshape(3, -1)
    q, qs = net(x).reshape(3, 4, -1), net(swapped).reshape(3, 4, -1)
    torch.testing.assert_close(qs[:, [1, 0, 2, 3]], q)


SOLVER_OPTS = {"total_steps": 320, "num_envs": 8, "learning_starts": 64, "batch_size": 16,
               "hidden": [16], "eval_every": 10}


def test_dqn_solver_conforms_and_caches(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AOIBENCH_CACHE", str(tmp_path / "cache"))
    inst = inst_of(2)
    res = check_solver(Dqn(**SOLVER_OPTS), inst, time_limit_s=20)
    assert res is not None and res.meta["cached"] is False
    again = Dqn(**SOLVER_OPTS).solve(inst, seed=0, time_limit_s=20)
    assert again.meta["cached"] is True
    np.testing.assert_array_equal(again.plan.moves, res.plan.moves)
    assert len(list((tmp_path / "cache").glob("*.pt"))) == 1
    assert again.anytime == res.anytime and len(again.anytime) >= 2  # the stored curve
    # every point is a plan (the kept, best-so-far plan), and the harness agrees with it
    from aoibench.harness.cell import solve_cell
    from aoibench.problem.anytime import AnytimePoint

    assert all(isinstance(p, AnytimePoint) for p in res.anytime)
    row = solve_cell(inst, "dqn", time_limit_s=20, options=SOLVER_OPTS)
    assert row["status"] == "feasible", row["message"]
    assert [s for _, s in row["anytime"][:-1]] == [p.weighted_aoi for p in res.anytime]
    assert "warnings" not in row
    with pytest.raises(InputError, match="unknown option"):
        Dqn(bogus=1)
    with pytest.raises(InputError, match="trained on instance"):
        Dqn(checkpoint=res.meta["checkpoint"], **SOLVER_OPTS).solve(inst_of(1), time_limit_s=5)


def test_train_command_writes_checkpoint_and_curve(tmp_path: Path) -> None:
    src = tmp_path / "i.yaml"
    src.write_text(json.dumps({"name": "cli-dqn", "grid": {"size": 5}, "horizon": 10,
                               "devices": {"count": 2, "seed": 0}, "energy": {"quanta": 40}}))
    out = tmp_path / "m.pt"
    r = CliRunner().invoke(app, ["train", str(src), "--steps", "400", "--seed", "1",
                                 "--out", str(out)])
    assert r.exit_code == 0, r.output
    ck = load_checkpoint(out, load_instance(src))
    assert ck.config.total_steps == 400 and ck.seed == 1
    header = (tmp_path / "m.curve.csv").read_text().splitlines()[0]
    assert "greedy_weighted_aoi" in header and "eps" in header
    bad = CliRunner().invoke(app, ["train", str(src), "--steps", "10", "--head", "nope"])
    assert bad.exit_code == 2


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_trains_on_cuda() -> None:
    res = train(inst_of(1), replace(TINY, device="cuda"), seed=0)
    assert res.stats["updates"] > 0


def test_n_step_returns_and_terminal_flush() -> None:
    from aoibench.drl.buffers import NStep

    ns = NStep(3, 0.5)
    obs = [np.full((2, 1), float(t)) for t in range(5)]
    rew = [np.array([1.0, 10.0]) * (t + 1) for t in range(4)]
    act, mask = np.zeros((2, 1), dtype=np.int64), np.ones((2, 1), dtype=bool)
    out = []
    for t in range(4):
        out += ns.push(obs[t], act, rew[t], obs[t + 1], t == 3, mask)
    # t=0..1 are 3-step (bootstrapped from obs 3, 4); t=2, 3 are flushed at the terminal.
    assert [tr[0][0, 0] for tr in out] == [0.0, 1.0, 2.0, 3.0]
    np.testing.assert_allclose(out[0][2], np.array([1, 10]) * (1 + 0.5 * 2 + 0.25 * 3))
    np.testing.assert_allclose(out[1][2], np.array([1, 10]) * (2 + 0.5 * 3 + 0.25 * 4))
    np.testing.assert_allclose(out[2][2], np.array([1, 10]) * (3 + 0.5 * 4))
    np.testing.assert_allclose(out[3][2], np.array([1, 10]) * 4)
    assert [tr[3][0, 0] for tr in out] == [3.0, 4.0, 4.0, 4.0]
    assert [tr[4][0] for tr in out] == [0.0, 1.0, 1.0, 1.0]


def test_presets_and_unknown_options() -> None:
    fast = DqnConfig.from_options({"preset": "fast", "double": True})
    assert fast.head == "factored" and fast.double and fast.schedule == "learned"
    assert DqnConfig.from_options({"preset": "default"}) == DqnConfig()
    paper = DqnConfig.from_options({"preset": "paper"})
    assert (paper.obs, paper.schedule, paper.head, paper.double, paper.n_step) == \
        ("flat", "learned", "auto", False, 1)
    assert DqnConfig().total_steps is None  # budget-true: no cap unless asked
    with pytest.raises(InputError, match="unknown DQN preset"):
        DqnConfig.from_options({"preset": "turbo"})
    with pytest.raises(InputError, match="unknown DQN option"):
        DqnConfig.from_options({"lr": 1e-3, "learning_rate": 1e-3})


def test_training_leaves_global_torch_state_alone() -> None:
    threads = torch.get_num_threads()
    torch.manual_seed(123)
    expect = torch.rand(3)
    torch.manual_seed(123)
    train(inst_of(1), replace(TINY, threads=1 if threads != 1 else 2), seed=0)
    assert torch.get_num_threads() == threads
    torch.testing.assert_close(torch.rand(3), expect)


@pytest.mark.slow  # CI runs it (the slow tier); the fast tier's DRL run that learns: test_ppo.py
def test_fast_preset_learns_the_paper_instance() -> None:
    """A fixed number of steps (not a time budget): the greedy plan must beat the random walk
    with uniform scheduling by 20% and come within 10% of greedy-max-age."""
    from aoibench.solvers.registry import make_solver, solver_names

    inst = load_instance(ROOT / "instances" / "paper" / "fig3-9dir-u1-d5.yaml")
    res = train(inst, DqnConfig.from_options({"preset": "fast", "total_steps": 200_000}), seed=0)
    rwu = np.mean([evaluate(inst, make_solver("random-walk-uniform").solve(inst, seed=s).plan)
                   .weighted_aoi for s in range(5)])
    assert res.stats["best_weighted_aoi"] <= 0.8 * rwu
    if "greedy-max-age" in solver_names():
        ref = evaluate(inst, make_solver("greedy-max-age").solve(inst).plan).weighted_aoi
        assert res.stats["best_weighted_aoi"] <= 1.10 * ref


@pytest.mark.slow  # the fast tier: a DQN cell's share of its limit (tests/test_drl_shape.py)
def test_budget_true_training_stops_at_the_time_limit_with_a_trace(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """total_steps unset: the time limit stops training; the anytime trace is the evaluations'
    [s since solve() started, score of the kept plan], ordered, inside the limit."""
    monkeypatch.setenv("AOIBENCH_CACHE", str(tmp_path / "cache"))
    inst = inst_of(1)
    opts = {"num_envs": 8, "learning_starts": 64, "batch_size": 16, "hidden": [16],
            "eval_every": 20}
    res = Dqn(**opts).solve(inst, seed=0, time_limit_s=3.0)
    assert res.meta["train_stopped_by"] == "time_limit" and not res.meta["train_complete"]
    assert res.meta["learned"] == "moves"
    trace = res.anytime
    assert len(trace) >= 2
    walls = [w for w, _ in trace]
    assert walls == sorted(walls) and 0.0 < walls[0] and walls[-1] <= 3.0
    scores = [s for _, s in trace]
    assert scores == sorted(scores, reverse=True)  # keep_best: the held plan never worsens
    final = evaluate(inst, res.plan).weighted_aoi
    assert final == pytest.approx(scores[-1])
    with pytest.raises(InputError, match="never stop"):
        train(inst, replace(TINY, total_steps=None), seed=0)


@pytest.mark.parametrize(("options", "key"), [
    ({"n_step": "x"}, "n_step"), ({"double": 3}, "double"), ({"preset": "turbo"}, "preset"),
    ({"bogus": 1}, "bogus"), ({"head": "nope"}, "head"), ({"obs": "flat"}, "head"),
    ({"total_steps": 0}, "total_steps"), ({"hidden": "wide"}, "hidden"),
])
def test_bad_options_are_refused_when_the_solver_is_built(options: dict, key: str) -> None:
    with pytest.raises(InputError) as err:
        Dqn(**options)
    assert err.value.field == f"--option dqn.{key}"


def test_bad_option_exits_2_before_training(tmp_path: Path) -> None:
    src = tmp_path / "i.yaml"
    src.write_text(json.dumps({"name": "cli-bad", "grid": {"size": 5}, "horizon": 10,
                               "devices": {"count": 2, "seed": 0}, "energy": {"quanta": 40}}))
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["run", str(src), "--solvers", "dqn", "--option",
                                 "dqn.n_step=x", "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "dqn.n_step" in r.output
    assert not (out / "cells").exists() or not any((out / "cells").iterdir())


def test_rule_schedule_serves_the_largest_weighted_age_covered_device() -> None:
    inst = parse_instance({
        "name": "rule", "grid": {"size": 6}, "horizon": 20, "directions": 9,
        "uav": {"count": 3}, "devices": {"count": 6, "seed": 4, "coverage_radius_m": 250,
                                          "weights": [1, 3, 2, 5, 1, 4]},
        "energy": {"quanta": 60},
    })
    rng = np.random.default_rng(0)
    state = initial_state(inst, 5)
    for _ in range(6):  # wander to states with unequal ages
        state, _ = step(inst, state, rng.integers(0, 9, (5, 3)), rng.integers(0, 7, (5, 3)))
    sched = rule_schedule(inst, state)
    wa = state.age * np.asarray(inst.weights)
    cover = inst.tables.cover
    for b in range(5):
        taken: set[int] = set()
        for u in range(3):
            free = [d for d in range(inst.n_devices)
                    if cover[state.pos[b, u], d] and d not in taken]
            if not free:
                assert sched[b, u] == 0
                continue
            best = max(free, key=lambda d: (wa[b, d], -d))
            assert sched[b, u] == best + 1
            taken.add(best)


def test_dqn_demo_is_a_separate_hybrid_seeded_with_greedy_episodes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from aoibench.solvers.dqn_demo import DqnDemo

    monkeypatch.setenv("AOIBENCH_CACHE", str(tmp_path / "cache"))
    inst = inst_of(2)
    res = check_solver(DqnDemo(**SOLVER_OPTS), inst, time_limit_s=20)
    assert res is not None and "demo-" in Path(res.meta["checkpoint"]).name
    # The demonstration episodes fill the replay before the agent's own transitions count.
    cfg = replace(TINY, total_steps=16, learning_starts=10**6, eval_every=10**6)
    demo = DqnDemo().demonstration(inst, cfg.resolve(inst))
    assert demo.shape == (inst.horizon, inst.n_uav)
    seeded = train(inst, cfg, seed=0, demo=demo)
    assert seeded.stats["env_steps"] == 16 and seeded.stats["episodes"] >= 4 * cfg.num_envs
