"""The generalising policy: the shipped checkpoint on grids and fleets it never saw, its
search, its budget, stale checkpoints, and a training run that resumes after a kill."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from aoibench.problem import InputError, evaluate, parse_instance
from aoibench.problem.distribution import content_hash, load_distribution, parse_distribution
from aoibench.solvers.ppo_general import SHIPPED, PpoGeneral
from aoibench.solvers.random_walk import RandomWalk
from tests.conftest import slow_except

torch = pytest.importorskip("torch")

TINY = {
    "name": "tiny-mixed", "grid": {"min": 5, "max": 6}, "uavs": {"min": 1, "max": 2},
    "devices": {"min": 2, "max": 4}, "radius_m": {"min": 100, "max": 200},
    "horizon": {"min": 8, "max": 12}, "directions": [5, 9],
    "splits": {"train": {"seed": 1}, "validation": {"seed": 2, "count": 2},
               "test": {"seed": 3, "count": 2}},
}


def unseen(n: int, u: int, d: int, dirs: int, seed: int = 7):
    """An instance with depots spread over the grid and a battery that can cross it."""
    q = n // 4
    depots = [[q, q], [n - 1 - q, q], [q, n - 1 - q], [n - 1 - q, n - 1 - q]]
    return parse_instance({
        "name": f"unseen-{n}-u{u}", "grid": {"size": n}, "horizon": 3 * n, "directions": dirs,
        "uav": {"count": u}, "depots": depots,
        "energy": {"battery_j": 50.0 * 20 * n, "quanta": 20 * n},
        "devices": {"count": d, "seed": seed, "coverage_radius_m": 200,
                    "weights": [float(1 + k % 3) for k in range(d)]}})


UNSEEN = [(7, 1, 6, 9), (7, 6, 8, 5), (27, 1, 40, 9), (27, 6, 60, 5)]


# The fast tier: a small grid with a fleet larger than any of uav-mixed's; the slow tier: all.
@pytest.mark.parametrize(("n", "u", "d", "dirs"), slow_except(UNSEEN, (7, 6, 8, 5)))
def test_beats_the_random_walk_on_unseen_grids_and_fleets(n: int, u: int, d: int,
                                                          dirs: int) -> None:
    inst = unseen(n, u, d, dirs)
    inst.tables  # noqa: B018 - set-up is the loader's work, not the solver's
    solver = PpoGeneral()
    solver.warm_up()  # as a cell's worker does before the clock (checkpoint, torch)
    res = solver.solve(inst, seed=0, time_limit_s=1.5)  # greedy + symmetries + samples
    ours = evaluate(inst, res.plan).weighted_aoi
    walks = [evaluate(inst, RandomWalk().solve(inst, seed=s).plan).weighted_aoi
             for s in range(3)]
    assert ours < min(walks)
    assert res.meta["out_of_distribution"]  # none of these is in uav-mixed's ranges


@pytest.mark.slow  # the fast tier: the default search (greedy, symmetries, samples) above
def test_greedy_is_deterministic_and_search_never_worse() -> None:
    inst = load_distribution("uav-mixed").instance("test", 0)
    a = PpoGeneral(search="greedy").solve(inst, seed=0, time_limit_s=10)
    b = PpoGeneral(search="greedy").solve(inst, seed=0, time_limit_s=10)
    assert np.array_equal(a.plan.moves, b.plan.moves)
    assert np.array_equal(a.plan.schedule, b.plan.schedule)
    sym = PpoGeneral(search="symmetry").solve(inst, seed=0, time_limit_s=60)
    assert sym.meta["rounds"] == {"greedy": 1, "symmetry": 1, "sample": 0}
    assert not sym.meta["out_of_distribution"]
    c = PpoGeneral(search="sample").solve(inst, seed=0, time_limit_s=3)
    greedy = evaluate(inst, a.plan).weighted_aoi
    assert evaluate(inst, sym.plan).weighted_aoi <= greedy + 1e-9
    searched = evaluate(inst, c.plan).weighted_aoi
    assert searched <= greedy + 1e-9
    # The trace holds re-simulated scores that only improve, the last one the plan's.
    scores = [s for _, s in c.anytime]
    assert scores == sorted(scores, reverse=True) and scores[-1] == pytest.approx(searched)


def test_a_tight_limit_still_returns_a_plan_in_time() -> None:
    inst = unseen(41, 4, 80, 9)
    inst.tables  # noqa: B018 - instance set-up is the loader's, not the solver's
    start = time.perf_counter()
    res = PpoGeneral().solve(inst, seed=0, time_limit_s=0.05)
    assert time.perf_counter() - start < 2.0  # the limit plus slack for a loaded machine
    assert res.status == "timeout" and "time limit" in res.meta["message"]
    assert len(res.plan.moves) == inst.horizon


def test_a_play_cut_by_its_deadline_ends_by_it_hover_tail_included() -> None:
    """Past the point where the slots left could no longer all be hovered by the deadline the
    network is not asked again: the plan, hover tail and all, is back by the deadline (plus a
    slot's slack), and every slot from the cut on hovers."""
    from aoibench.drl.decode import play
    from aoibench.drl.training import torch_threads
    from aoibench.problem import initial_state
    from aoibench.problem.geometry import cover_geometry
    from aoibench.solvers.ppo_general import _load

    net, _ = _load(str(SHIPPED.resolve()), SHIPPED.stat().st_mtime_ns)
    inst = unseen(41, 4, 80, 9)  # 123 slots
    inst.tables  # noqa: B018 - set-up is not what is timed here (the solver builds it first)
    cover_geometry(inst)
    stats: dict = {}
    with torch_threads(1):  # as the solver plays (more threads only wait on a busy machine)
        begin = time.perf_counter()
        play([inst], [initial_state(inst, 1)], net, None, candidates=30, sequential=True)
        whole = time.perf_counter() - begin
        deadline = time.perf_counter() + whole / 4
        plans = play([inst], [initial_state(inst, 1)], net, None, deadline=deadline,
                     stats=stats, candidates=30, sequential=True)
        assert time.perf_counter() < deadline + 0.15
    cut = stats["stopped_at"]
    assert cut is not None and 0 < cut < inst.horizon
    moves = plans[0][0][0]
    assert moves.shape == (inst.horizon, inst.n_uav) and (moves[cut:] == 0).all()


def test_candidates_read_the_nearest_devices_and_all_when_k_covers_d() -> None:
    from aoibench.drl.features import observe_tokens as observe
    from aoibench.problem import initial_state, step
    from aoibench.problem.geometry import cover_geometry

    inst = unseen(15, 3, 20, 9)
    state = initial_state(inst, 2)
    rng = np.random.default_rng(0)
    for _ in range(4):  # somewhere off the depots, ages apart
        state, _ = step(inst, state, rng.integers(0, 9, (2, 3)), np.ones((2, 3), np.int64))
    full = observe(inst, state)
    same = observe(inst, state, candidates=inst.n_devices)
    for name in ("dev", "delta", "dev_mask", "uav", "move_mask"):
        assert np.array_equal(getattr(full, name), getattr(same, name))
    k = 6
    few = observe(inst, state, candidates=k)
    assert few.dev.shape == (6, k, full.dev.shape[2])
    dist = cover_geometry(inst).dist[state.pos].reshape(6, -1)
    for row in range(6):
        pick = np.lexsort((np.arange(inst.n_devices), dist[row]))[:k]
        idx = np.sort(pick)  # the k nearest, ties to the lower index, in device order
        assert np.array_equal(few.dev[row], full.dev[row, idx])
        assert np.array_equal(few.delta[row], full.delta[row, idx])
    assert np.array_equal(few.uav, full.uav) and np.array_equal(few.move_mask, full.move_mask)


def test_candidate_plans_are_valid_and_equal_the_full_decoding_when_k_covers_d() -> None:
    inst = unseen(15, 3, 20, 9)
    full = PpoGeneral(search="greedy", candidates=0).solve(inst, seed=0, time_limit_s=30)
    same = PpoGeneral(search="greedy", candidates=20).solve(inst, seed=0, time_limit_s=30)
    assert np.array_equal(full.plan.moves, same.plan.moves)
    assert np.array_equal(full.plan.schedule, same.plan.schedule)
    few = PpoGeneral(search="greedy", candidates=5).solve(inst, seed=0, time_limit_s=30)
    assert few.status == "feasible" and few.meta["candidates"] == 5
    assert len(few.plan.moves) == inst.horizon  # make_plan validated it against the instance
    assert np.isfinite(evaluate(inst, few.plan).weighted_aoi)


def test_a_pack_leaving_one_depot_splits_when_its_uavs_choose_in_turn() -> None:
    from aoibench.drl.decode import tie_rank
    from aoibench.problem import initial_state
    from aoibench.problem.scoring import simulate_plan

    doc = {"name": "pack", "grid": {"size": 15}, "horizon": 40, "directions": 9,
           "uav": {"count": 4}, "depots": [[7, 7]],
           "devices": {"count": 20, "seed": 3, "coverage_radius_m": 150}}
    inst = parse_instance(doc)
    assert tie_rank(initial_state(inst, 2)).tolist() == [[0, 1, 2, 3]] * 2

    def shared(sequential: bool) -> float:
        """Share of UAV-slots with a teammate in the same cell."""
        res = PpoGeneral(search="greedy", sequential=sequential).solve(inst, time_limit_s=30)
        pos = simulate_plan(inst, res.plan).pos[0, 1:]  # [T, U]
        return float(((pos[:, :, None] == pos[:, None, :]).sum(2) > 1).mean())

    assert shared(False) == 1.0  # one forward, same tokens: the pack flies as one UAV
    assert shared(True) < 0.5


def test_sequential_decoding_in_training_equals_its_inference_form() -> None:
    """Training rollouts decode as the solver does (one `decode.play`: twins choose in turn,
    K nearest devices): on a fixed seed the rollout that records for PPO plays the moves the
    inference play does, greedy and sampled, and the solver's greedy plan is that play's;
    each recorded row is what the forward that chose its move saw (its log-probability)."""
    from aoibench.drl.buffers import TokenRollout
    from aoibench.drl.decode import play, tie_rank
    from aoibench.drl.features import stack
    from aoibench.problem import initial_state
    from aoibench.solvers.ppo_general import _load

    inst = parse_instance({"name": "pack", "grid": {"size": 9}, "horizon": 16, "directions": 9,
                           "uav": {"count": 3}, "depots": [[4, 4]],
                           "devices": {"count": 12, "seed": 3, "coverage_radius_m": 150}})
    assert tie_rank(initial_state(inst, 1)).max() == 2  # a pack: the twins are asked again
    net, _ = _load(str(SHIPPED.resolve()), SHIPPED.stat().st_mtime_ns)
    for seed in (None, 5):  # greedy, then sampled with the same draws
        def rng(s: int | None = seed) -> np.random.Generator | None:
            return None if s is None else np.random.default_rng(s)

        bufs = [TokenRollout()]
        trained = play([inst], [initial_state(inst, 4)], net, rng(), bufs, candidates=8,
                       sequential=True)
        used = play([inst], [initial_state(inst, 4)], net, rng(), candidates=8,
                    sequential=True)
        for a, b in zip(trained[0], used[0], strict=True):
            np.testing.assert_array_equal(a, b)
        acts = np.stack(bufs[0].action)  # [T, B*U]
        np.testing.assert_array_equal(acts.reshape(inst.horizon, 4, 3),
                                      trained[0][0].transpose(1, 0, 2))
        with torch.no_grad():
            logits, _ = net.run(stack(bufs[0].tokens))
        lp = torch.log_softmax(logits, 1).gather(1, torch.as_tensor(acts.reshape(-1))[:, None])
        np.testing.assert_allclose(lp[:, 0].numpy(), np.concatenate(bufs[0].logp), atol=1e-5)
    res = PpoGeneral(search="greedy", candidates=8).solve(inst, time_limit_s=30)
    bufs = [TokenRollout()]
    (moves, _, _), = play([inst], [initial_state(inst, 1)], net, None, bufs, candidates=8,
                          sequential=True)
    np.testing.assert_array_equal(np.asarray(res.plan.moves), moves[0])


def test_test_split_never_drawn_for_training() -> None:
    """The shipped checkpoint trained on no test instance, and loads under this code's token
    layout (refused the day the layout changes without a retrain)."""
    from aoibench.solvers.ppo_general import _load

    _load(str(SHIPPED.resolve()), SHIPPED.stat().st_mtime_ns)  # raises on a layout mismatch
    blob = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    drawn = set(blob["drawn"])
    dist = load_distribution(blob["distribution"])
    test = {content_hash(dist.instance("test", i)) for i in range(dist.split_count("test"))}
    assert drawn and not drawn & test


def test_stale_checkpoint_is_refused_with_how_to_retrain(tmp_path: Path) -> None:
    blob = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    blob["net"] = dict(blob["net"], layout=blob["net"]["layout"] + 1)
    bad = tmp_path / "stale.pt"
    torch.save(blob, bad)
    inst = unseen(7, 1, 4, 9)
    with pytest.raises(InputError, match="retrain"):
        PpoGeneral(checkpoint=str(bad)).solve(inst, time_limit_s=5)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable"):
        PpoGeneral(checkpoint=str(junk)).solve(inst, time_limit_s=5)
    assert PpoGeneral(checkpoint=str(tmp_path / "none.pt")).applicable(inst)


@pytest.mark.slow  # the fast tier trains (test_training_is_reproducible_with_steps, below)
def test_killed_training_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    src = tmp_path / "tiny.yaml"
    src.write_text(yaml.safe_dump(TINY))
    out = tmp_path / "m.pt"
    code = (
        "import sys; from pathlib import Path\n"
        "from aoibench.problem.distribution import load_distribution\n"
        "from aoibench.drl.ppo_general import GeneralConfig, train\n"
        "cfg = GeneralConfig(instances=2, copies=2, val_count=2, save_every_s=0.0,"
        " eval_every_s=1e9)\n"
        f"train(load_distribution({str(src)!r}), Path({str(out)!r}), cfg, time_limit_s=600)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not out.exists():
            time.sleep(0.2)
        time.sleep(1.0)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert out.exists(), "no checkpoint written before the kill"
    from aoibench.drl.ppo_general import GeneralConfig, load, train

    before = load(out)["stats"]["iteration"]
    cfg = GeneralConfig(instances=2, copies=2, val_count=2, save_every_s=0.0, eval_every_s=1e9)
    res = train(load_distribution(src), out, cfg, time_limit_s=load(out)["stats"]["train_s"]
                + 1.0)
    assert before >= 1 and res.stats["iteration"] > before  # went on, did not start again
    assert out.with_suffix(".curve.csv").exists()
    other = parse_distribution({**TINY, "name": "other"}, source="other")
    with pytest.raises(InputError, match="another config"):
        train(other, out, cfg, time_limit_s=1.0)


def test_training_is_reproducible_with_steps(tmp_path: Path) -> None:
    from aoibench.drl.ppo_general import GeneralConfig, load, train

    dist = parse_distribution(TINY, source="tiny")
    cfg = GeneralConfig(instances=2, copies=2, val_count=1, total_steps=200)
    a = train(dist, tmp_path / "a.pt", cfg, seed=3)
    b = train(dist, tmp_path / "b.pt", cfg, seed=3)
    wa, wb = load(a.path)["state_dict"], load(b.path)["state_dict"]
    assert a.stats["env_steps"] == b.stats["env_steps"] <= 200
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.mark.slow  # not in the CI budget: a DRL run that learns is there (tests/test_dqn.py)
def test_short_training_improves_on_its_untrained_score(tmp_path: Path) -> None:
    from aoibench.drl.ppo_general import GeneralConfig, train

    spec = {**TINY, "grid": {"min": 7, "max": 9}, "devices": {"min": 4, "max": 8},
            "radius_m": {"min": 150, "max": 250}, "horizon": {"min": 30, "max": 40},
            "splits": {**TINY["splits"], "validation": {"seed": 2, "count": 6}}}
    dist = parse_distribution(spec, source="small")
    # a budget of transitions, not seconds: a loaded machine gets the same updates, slower
    cfg = GeneralConfig(instances=4, copies=8, val_count=6, eval_every_s=1e9, total_steps=50_000)
    res = train(dist, tmp_path / "m.pt", cfg, seed=0, time_limit_s=600)
    assert res.stats["stopped_by"] == "steps"
    first, last = res.curve[0]["val_weighted_aoi"], res.curve[-1]["val_weighted_aoi"]
    assert last < 0.9 * first, (first, last)
    assert np.isfinite(res.stats["env_steps_per_s"])


def test_an_instance_over_the_memory_estimate_is_not_applicable(monkeypatch) -> None:
    city = parse_instance({"name": "city", "grid": {"size": 201}, "horizon": 600,
                           "uav": {"count": 32}, "devices": {"count": 2000, "seed": 0}})
    small = unseen(7, 1, 4, 9)
    monkeypatch.setenv("AOIBENCH_CELL_MEMORY_MB", "4096")  # a cell's --memory-limit 4096
    why = PpoGeneral().applicable(city)
    assert why is not None and "needs ~" in why and "over the 4 GB cell memory limit" in why
    assert PpoGeneral().applicable(small) is None
    assert PpoGeneral(search="greedy").memory_mb(city) < PpoGeneral().memory_mb(city)
    assert PpoGeneral().memory_mb(small) < 4096 < PpoGeneral().memory_mb(city)


def test_the_network_shape_is_read_from_the_checkpoint(tmp_path: Path) -> None:
    from aoibench.drl.nets import NetConfig, build_attention
    from aoibench.solvers.ppo_general import _load

    blob = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    narrow = NetConfig(hidden=16)
    path = tmp_path / "h16.pt"
    weights = build_attention(narrow, 1).state_dict()
    torch.save(dict(blob, net=narrow.identity(), state_dict=weights), path)
    inst = unseen(7, 2, 5, 9)
    res = PpoGeneral(checkpoint=str(path), search="greedy").solve(inst, time_limit_s=5)
    assert evaluate(inst, res.plan).weighted_aoi > 0
    net, _ = _load(str(path.resolve()), path.stat().st_mtime_ns)
    assert net.cfg.hidden == 16 and net.dev_in[0].out_features == 16
    torch.save(dict(blob, net=dict(narrow.identity(), hidden=0)), path)
    with pytest.raises(InputError, match="retrain"):
        PpoGeneral(checkpoint=str(path)).solve(inst, time_limit_s=5)


def test_training_skips_validation_and_test_instances() -> None:
    from aoibench.drl.data import draw_train, held_out_hashes

    dist = parse_distribution(TINY, source="tiny")
    held = held_out_hashes(dist, 1)
    leak = {0: ("test", 1), 2: ("validation", 1)}  # beyond val_count 1: the whole split

    class Leaky:  # a train stream that draws a test and a validation instance
        def instance(self, split: str, i: int):
            return dist.instance(*leak[i]) if split == "train" and i in leak else \
                dist.instance(split, i)

    st, drawn = {"next_index": 0}, []
    insts = draw_train(Leaky(), st, held, drawn, 3)  # type: ignore[arg-type]
    assert st["next_index"] == 5 and len(insts) == len(drawn) == 3
    assert {content_hash(dist.instance(*s)) for s in leak.values()} <= held
    assert not set(drawn) & held
