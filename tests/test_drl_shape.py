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
    res = get_solver(name)(**options).solve(inst(), seed=0, time_limit_s=10.0)
    assert res.meta["train_budget_s"] == 10.0
    assert res.meta["train_limit_s"] == pytest.approx(train_limit_s(10.0)) == 8.5
    assert res.meta["cached"] is False and res.meta["train_complete"] is True
    again = get_solver(name)(**options).solve(inst(), seed=0, time_limit_s=10.0)
    assert again.meta["cached"] is True and again.anytime == res.anytime
