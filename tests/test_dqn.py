"""The DQN: every option trains, heads agree with their definitions, seeding, checkpoints,
the factored head at hard-instance sizes, the solver and the `train` command."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from aoibench.cli import app
from aoibench.drl.checkpoint import load_checkpoint, save_checkpoint
from aoibench.drl.dqn import (
    DqnConfig,
    QFunction,
    build_qnet,
    greedy_plan,
    joint_mask,
    load_net,
    train,
)
from aoibench.drl.env import Layout
from aoibench.problem import InputError, evaluate, load_instance, make_plan, parse_instance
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


OPTIONS = [
    {},
    {"head": "factored"},
    {"double": True},
    {"dueling": True},
    {"head": "factored", "dueling": True},
    {"n_step": 3},
    {"mask_target": True},
    {"mask_uncovered": True},
    {"head": "factored", "double": True, "dueling": True, "n_step": 3, "mask_target": True},
]


@pytest.mark.parametrize("options", OPTIONS, ids=lambda o: ",".join(o) or "paper")
@pytest.mark.parametrize("uavs", [1, 2])
def test_each_option_trains(options: dict, uavs: int) -> None:
    inst = inst_of(uavs)
    cfg = replace(TINY, **options)
    res = train(inst, cfg, seed=0)
    assert res.stats["updates"] > 0 and res.stats["complete"]
    assert res.config.head == options.get("head", "joint")
    assert np.isfinite([r["loss"] for r in res.curve[1:]]).all()
    with torch.random.fork_rng():
        torch.manual_seed(0)
        init = build_qnet(res.config, Layout.of(inst)).state_dict()
    assert weights_changed(init, res.state_dict)
    net = load_net(inst, res.config, res.state_dict)
    moves, sched = greedy_plan(inst, net, res.config)
    score = evaluate(inst, make_plan(inst, "dqn", moves, sched))
    assert score.weighted_aoi == pytest.approx(min(r["greedy_weighted_aoi"] for r in res.curve))


def test_table_ii_defaults_per_uav_count() -> None:
    one = DqnConfig().resolve(inst_of(1))
    two = DqnConfig().resolve(inst_of(2))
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


@pytest.mark.parametrize("head", ["joint", "factored"])
def test_greedy_action_attains_the_masked_max(head: str) -> None:
    inst = inst_of(2)
    cfg = replace(TINY, head=head, dueling=True).resolve(inst)
    lay = Layout.of(inst)
    qf = QFunction(cfg, lay)
    torch.manual_seed(0)
    q = build_qnet(cfg, lay)(torch.randn(7, lay.obs_dim))
    mask = torch.as_tensor(np.random.default_rng(1).random((7, int(lay.nvec.sum()))) < 0.7)
    mask[:, 0] = True  # hover is always allowed
    mask[:, lay.nvec[0]] = True
    mask[:, lay.nvec[:2].sum()] = True
    mask[:, lay.nvec[:3].sum()] = True
    a = qf.greedy(q, mask)
    offsets = np.concatenate([[0], np.cumsum(lay.nvec)])
    for k in range(len(lay.nvec)):  # greedy never picks a masked component
        assert mask[torch.arange(7), offsets[k] + a[:, k]].all()
    torch.testing.assert_close(qf.value_at(q, a), qf.best(q, mask))
    assert (qf.best(q, None) >= qf.best(q, mask) - 1e-6).all()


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
        load_checkpoint(path, inst, replace(TINY, double=True))
    # Where and how fast it runs is not part of the identity.
    load_checkpoint(path, inst, replace(TINY, threads=2, device="cpu"))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable DQN checkpoint"):
        load_checkpoint(tmp_path / "junk.pt", inst)


def test_factored_head_runs_where_a_joint_head_cannot() -> None:
    inst = load_instance(HARD_U4)
    assert inst.n_uav == 4 and inst.n_devices == 30
    with pytest.raises(InputError, match="joint head"):
        DqnConfig(head="joint").resolve(inst)
    assert "joint head" in Dqn(head="joint").applicable(inst)
    assert Dqn().applicable(inst) is None
    cfg = replace(TINY, hidden=(32,), total_steps=160, learning_starts=32, eval_every=10**6)
    res = train(inst, cfg, seed=0)
    assert res.config.head == "factored" and res.stats["updates"] > 0
    n_out = res.state_dict["adv.weight"].shape[0]
    assert n_out == 4 * (inst.directions + inst.n_devices + 1)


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
    with pytest.raises(InputError, match="unknown DQN option"):
        Dqn(bogus=1).solve(inst, seed=0, time_limit_s=5)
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
    from aoibench.drl.dqn import NStep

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
    assert fast.head == "factored" and fast.double
    assert DqnConfig.from_options({"preset": "paper"}) == DqnConfig()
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


@pytest.mark.slow
@pytest.mark.ci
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
