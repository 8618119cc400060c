"""The shape of the DRL code: drl/ never imports solvers/, every DRL solver shares one budget
rule and one solve, and the networks keep the state-dict keys stored checkpoints use."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from aoibench.problem import parse_instance
from aoibench.solvers.drl_base import DrlSolver, reserve_s, train_limit_s
from aoibench.solvers.registry import get_solver

DRL = Path(__file__).resolve().parents[1] / "aoibench" / "drl"


def imported_modules(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


@pytest.mark.parametrize("path", sorted(DRL.glob("*.py")), ids=lambda p: p.name)
def test_drl_never_imports_solvers(path: Path) -> None:
    bad = sorted(m for m in imported_modules(path) if m.startswith("aoibench.solvers"))
    assert not bad, f"{path.name} imports {bad}"


@pytest.mark.parametrize("name", ["dqn", "dqn-demo", "ppo"])
def test_every_drl_solver_shares_the_one_solve(name: str) -> None:
    cls = get_solver(name)
    assert issubclass(cls, DrlSolver)
    assert cls.solve is DrlSolver.solve and cls._cached_or_trained is DrlSolver._cached_or_trained


def test_one_reserve_rule() -> None:
    assert reserve_s(0.0) == pytest.approx(0.5)
    assert reserve_s(60.0) == pytest.approx(6.5)
    assert train_limit_s(300.0) == pytest.approx(269.5)
    assert train_limit_s(0.2) == pytest.approx(0.1)  # a floor, never a negative limit


def inst():
    return parse_instance({
        "name": "shape", "grid": {"size": 5}, "horizon": 12, "directions": 9,
        "uav": {"count": 2}, "devices": {"count": 3, "seed": 2, "coverage_radius_m": 150},
        "energy": {"quanta": 40},
    })


@pytest.mark.parametrize(("options", "keys"), [
    ({"head": "shared", "hidden": (8,)},
     {"torso.0.weight", "torso.0.bias", "adv.weight", "adv.bias", "value.weight", "value.bias"}),
    ({"preset": "paper", "hidden": (8,)}, {"torso.0.weight", "torso.0.bias", "adv.weight",
                                           "adv.bias"}),
])
def test_qnet_state_dict_keys_are_the_checkpoint_keys(options: dict, keys: set[str]) -> None:
    from aoibench.drl.dqn import DqnConfig, build_qnet

    i = inst()
    assert set(build_qnet(DqnConfig.from_options(options).resolve(i), i).state_dict()) == keys


@pytest.mark.parametrize("head", ["mlp", "field"])
def test_actor_critic_state_dict_keys_are_the_checkpoint_keys(head: str) -> None:
    from aoibench.drl.ppo import PpoConfig, build_agent

    i = inst()
    sd = build_agent(i, PpoConfig(head=head, hidden=(8,)).resolve(i)).state_dict()
    want = {f"{net}.{k}.{p}" for net in ("actor", "critic") for k in (0, 2)
            for p in ("weight", "bias")}
    if head == "field":
        want |= {f"urgency.{k}.{p}" for k in (0, 2) for p in ("weight", "bias")}
    assert set(sd) == want


@pytest.mark.parametrize(("name", "options"), [
    ("dqn", {"total_steps": 96, "num_envs": 8, "learning_starts": 32, "hidden": [8]}),
    ("ppo", {"total_steps": 96, "num_envs": 8, "hidden": [8]}),
])
def test_dqn_and_ppo_train_for_the_same_share_of_the_limit(
        name: str, options: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AOIBENCH_CACHE", str(tmp_path / "cache"))
    solver = get_solver(name)(**options)
    solver.warm_up()  # as the harness does before any clock: torch's import is not the cell's
    res = solver.solve(inst(), seed=0, time_limit_s=10.0)
    assert res.meta["train_budget_s"] == 10.0
    assert res.meta["train_limit_s"] == pytest.approx(train_limit_s(10.0)) == 8.5
    assert res.meta["cached"] is False and res.meta["train_complete"] is True
    again = get_solver(name)(**options).solve(inst(), seed=0, time_limit_s=10.0)
    assert again.meta["cached"] is True and again.anytime == res.anytime


# -- the checkpoint cache: a cell's result never depends on what ran before it ----------------

COMPLETE = {  # train to total_steps within a 2 s budget: deterministic, budget-free
    "dqn": {"total_steps": 96, "num_envs": 8, "learning_starts": 32, "hidden": [8]},
    "ppo": {"total_steps": 96, "num_envs": 8, "hidden": [8]},
}


def warm(name: str, **options: object) -> DrlSolver:
    """The solver as a cell gets it: warmed up (torch loaded) before its clock starts."""
    solver = get_solver(name)(**options)
    solver.warm_up()
    return solver


def _weights(res) -> dict:
    import torch

    return torch.load(res.meta["checkpoint"], weights_only=True)["state_dict"]


def _same_weights(a: dict, b: dict) -> bool:
    import torch

    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_a_budget_cut_checkpoint_serves_only_its_own_budget(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Budgets 2,1 and 1,2 (training until the limit): each cell trains for its own budget
    whatever ran before it, its file sits beside the other budget's, and a rerun of either
    cell returns that cell's own checkpoint, plan and trace."""
    import numpy as np

    options = {"num_envs": 8, "learning_starts": 32, "hidden": [8], "eval_every": 20}
    for order in ((2.0, 1.0), (1.0, 2.0)):
        monkeypatch.setenv("AOIBENCH_CACHE", str(tmp_path / f"cache-{order[0]:g}"))
        first = {b: warm("dqn", **options).solve(inst(), seed=0, time_limit_s=b)
                 for b in order}
        for b, res in first.items():
            assert res.meta["cached"] is False and res.meta["train_budget_s"] == b
            assert res.meta["train_complete"] is False
        assert first[1.0].meta["checkpoint"] != first[2.0].meta["checkpoint"]
        for b in order:
            again = warm("dqn", **options).solve(inst(), seed=0, time_limit_s=b)
            assert again.meta["cached"] is True
            assert again.meta["checkpoint"] == first[b].meta["checkpoint"]
            np.testing.assert_array_equal(again.plan.moves, first[b].plan.moves)
            assert again.anytime == first[b].anytime


@pytest.mark.parametrize("name", ["dqn", "ppo"])
def test_a_complete_checkpoint_serves_larger_budgets_with_the_weights_they_would_train(
        name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A run that trained all its total_steps without a deadline cut is what a larger budget
    trains too: served to a 5 s cell after a 2 s one, it equals a 5 s cell from an empty cache
    (weights and plan), while a smaller budget trains its own."""
    import numpy as np

    opts = COMPLETE[name]
    monkeypatch.setenv("AOIBENCH_CACHE", str(tmp_path / "a"))
    small = warm(name, **opts).solve(inst(), seed=0, time_limit_s=2.0)
    assert small.meta["train_complete"] is True and small.meta["cached"] is False
    served = warm(name, **opts).solve(inst(), seed=0, time_limit_s=5.0)
    assert served.meta["cached"] is True and served.meta["train_budget_s"] == 2.0
    smaller = warm(name, **opts).solve(inst(), seed=0, time_limit_s=1.5)
    assert smaller.meta["cached"] is False and smaller.meta["train_budget_s"] == 1.5
    monkeypatch.setenv("AOIBENCH_CACHE", str(tmp_path / "b"))
    fresh = warm(name, **opts).solve(inst(), seed=0, time_limit_s=5.0)
    assert fresh.meta["cached"] is False and fresh.meta["train_complete"] is True
    assert _same_weights(_weights(fresh), _weights(small))
    np.testing.assert_array_equal(fresh.plan.moves, served.plan.moves)
    np.testing.assert_array_equal(fresh.plan.schedule, served.plan.schedule)


def test_a_corrupt_cached_checkpoint_is_retrained_never_trusted(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Garbage bytes in this budget's cache file, or in a smaller budget's file that a complete
    run would have served from: the cell trains again, says so, and overwrites its file."""
    monkeypatch.setenv("AOIBENCH_CACHE", str(tmp_path / "cache"))
    opts = COMPLETE["dqn"]
    good = warm("dqn", **opts).solve(inst(), seed=0, time_limit_s=2.0)
    path = Path(good.meta["checkpoint"])
    smaller = path.with_name(path.name.replace("-b2.pt", "-b1.pt"))
    assert smaller != path
    path.rename(smaller)
    smaller.write_bytes(b"\x00garbage, not a torch file" * 8)
    res = warm("dqn", **opts).solve(inst(), seed=0, time_limit_s=2.0)
    assert res.meta["cached"] is False and Path(res.meta["checkpoint"]) == path
    assert "cache_refused" not in res.meta  # the garbage file was only a candidate
    path.write_bytes(b"\x00garbage, not a torch file" * 8)
    res = warm("dqn", **opts).solve(inst(), seed=0, time_limit_s=2.0)
    assert res.meta["cached"] is False and "not a readable DQN checkpoint" in res.meta[
        "cache_refused"]
    assert _same_weights(_weights(res), _weights(good))  # the file is whole again
    again = warm("dqn", **opts).solve(inst(), seed=0, time_limit_s=2.0)
    assert again.meta["cached"] is True and "cache_refused" not in again.meta


def test_cache_names_carry_the_budget() -> None:
    from aoibench.drl.checkpoint import budget_tag

    assert [budget_tag(b) for b in (3, 20.0, 2.5, 0.0, 1e6, 1 / 3)] == [
        "3", "20", "2.5", "0", "1000000", "0.333333"]
