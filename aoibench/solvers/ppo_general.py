"""One trained policy for any instance: the distribution PPO's checkpoint, no training."""

from __future__ import annotations

import time
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from aoibench.problem import Instance, make_plan
from aoibench.solvers.base import Solver, SolveResult

SHIPPED = Path(__file__).resolve().parent.parent / "models" / "ppo-general.pt"
DEFAULT_BUDGET_S = 10.0  # search time when the harness gives no limit
SEARCHES = ("greedy", "symmetry", "sample")
TOKEN_BUDGET = 120_000  # rows x devices per forward pass while sampling: bounds memory and time


#: Bytes per token (one UAV x one device it reads) of a forward pass: the float64 features and
#: move deltas `tokens.observe` builds, their float32 copies, and per unit of network width the
#: attention's [N, K, H] activations (embeddings, keys, values, their products).
TOKEN_BYTES, TOKEN_BYTES_PER_HIDDEN = 600, 24
#: Bytes per cell x device of one view of the instance (cover flags, tables, cover geometry
#: dist + nearest int32) and, once, of building the geometry (its float64 work arrays).
VIEW_BYTES, BUILD_BYTES = 10, 24
HIDDEN = 64  # the network width the estimate assumes when no checkpoint was read yet
_WIDTH: dict[str, int] = {}  # checkpoint path -> its network width, once `_load` read it


@lru_cache(maxsize=4)
def _load(path: str, mtime_ns: int) -> tuple[Any, dict[str, Any]]:
    """The network and the checkpoint's record, read once per process and file version; the
    network's shape (`hidden` included) is the checkpoint's, its token layout must be this
    code's (`aoibench.drl.ppo_general.load`)."""
    from aoibench.drl.ppo_general import load, net_from

    blob = load(path)
    _WIDTH[path] = int(blob["net"]["hidden"])
    return net_from(blob), blob


def memory_bytes(inst: Instance, *, views: int, sampled: bool, candidates: int | None,
                 hidden: int) -> int:
    """Peak bytes of a search's own arrays from the sizes alone (no table is built): `views`
    mapped copies of the instance plus the original (their tables and cover geometry, one
    geometry build), and the largest forward: the greedy round's UAVs, the symmetry round's
    of every view at once, a sampled round's copies (at most 64 a view, `TOKEN_BUDGET`
    tokens once there are more than one)."""
    c, d, u = inst.n_cells, inst.n_devices, inst.n_uav
    k = min(candidates or d, d)
    tables = (views + 1) * c * (VIEW_BYTES * d + 8 * 4 * inst.directions) + BUILD_BYTES * c * d
    copies = 64 if sampled else 1
    tokens = max(min(TOKEN_BUDGET, copies * views * u * k), views * u * k)
    forward = tokens * (TOKEN_BYTES + TOKEN_BYTES_PER_HIDDEN * hidden)
    plans = 2 * 8 * inst.horizon * u * copies * views
    return int(tables + forward + plans)


def out_of_distribution(inst: Instance, spec: dict[str, Any]) -> list[str]:
    """What puts `inst` outside the ranges the policy was trained on (empty: inside)."""
    out = []
    checks = (("grid", inst.n), ("uavs", inst.n_uav), ("devices", inst.n_devices),
              ("horizon", inst.horizon))
    for key, value in checks:
        r = spec.get(key, {})
        if r and not r["min"] <= value <= r["max"]:
            out.append(f"{key} {value} outside {r['min']}..{r['max']}")
    dirs = spec.get("directions")
    if dirs and inst.directions not in dirs:
        out.append(f"directions {inst.directions} not in {dirs}")
    r = spec.get("radius_m")
    radii = set(inst.coverage_radius_m)
    if r and any(not r["min"] <= x <= r["max"] for x in radii):
        out.append(f"radius outside {r['min']:g}..{r['max']:g} m")
    return out


class PpoGeneral(Solver):
    """The generalising policy (`aoibench.drl.ppo_general`): a device-attention network trained
    once over the `uav-mixed` distribution (`make train-general`), shipped in the package, that
    solves any instance without training. The network learns the moves; each UAV serves its
    covered device of largest theta*A (the rule schedule of `dqn` and `ppo`).

    Search (`search`): "greedy" decodes the argmax policy once; "symmetry" adds the greedy
    plans of the 7 other symmetries of the grid (`aoibench.problem.symmetry`: depots, devices
    and moves mapped together, the plan mapped back and re-simulated on the original
    instance); "sample" (default) then draws sampled rollouts of all 8 symmetries until the
    time limit (POMO-style multi-start), keeping the best re-simulated plan. A round of
    rollouts starts only when the previous round's duration says it fits in 90 % of the budget
    less 0.05 s and is dropped if it runs past 90 % (the symmetry round plays as many of the 7
    as fit, meta `symmetries_decoded`), and the greedy round itself hovers the UAVs for the
    slots left once hovering them would end past 80 % of the budget (status `timeout`; its
    hover tail is budgeted too), so the solver returns within its limit. The limit counts
    from the call: the checkpoint, torch and the first forward are loaded by `warm_up`,
    before any clock (a direct call without one pays them inside its limit). `anytime`
    has one point per improvement.

    Decoding at scale (an instance of the training ranges whose UAVs never share a cell,
    energy and mode is decoded as before): each UAV reads its `candidates` nearest devices
    (`aoibench.drl.features.observe_tokens`; default the most devices a training instance
    had), so the
    attention sees a neighbourhood of the size it learned on, not 500 tokens that dilute it,
    and a forward costs O(U K), not O(U D); and UAVs that share a cell, energy and mode (a pack
    leaving one depot) choose in turn, each seeing the teammates before it at the cells their
    moves lead to (`aoibench.drl.decode.break_ties`): with identical tokens one forward gives a pack
    one move, and it would fly as one UAV to the horizon. The network picks every move.

    Options: `checkpoint` (a path; default the shipped one), `search`, `symmetries` (1 or 8),
    `candidates` (0: all devices), `sequential` (default true). An instance outside the
    training ranges still gets a plan, and the meta field `message` says what is out of
    distribution.

    Memory: `memory_mb` estimates the peak from the sizes (the views, the largest forward) and
    `applicable` refuses an instance over the cell's limit (`n/a` with the estimate, as the
    other DRL solvers), never an OOM kill halfway. The network's shape is the checkpoint's;
    one of another token layout is refused, saying how to retrain.
    """

    name: ClassVar[str] = "ppo-general"
    summary: ClassVar[str] = ("one PPO policy trained over a distribution; greedy, symmetries "
                              "and sampled rollouts, no per-instance training")
    uses_seed: ClassVar[bool] = True
    #: How many sampled rounds fit depends on the machine's speed, so the plan of the default
    #: search can differ between runs; `search="greedy"` (and "symmetry") is deterministic.
    deterministic: ClassVar[bool] = False
    family: ClassVar[str] = "drl"
    option_types: ClassVar[dict[str, type | tuple[type, ...]] | None] = {
        "checkpoint": str, "search": str, "symmetries": int, "candidates": int,
        "sequential": bool}

    @classmethod
    def check_options(cls, options: dict[str, Any]) -> None:
        super().check_options(options)
        from aoibench.problem import InputError

        if options.get("search", "sample") not in SEARCHES:
            raise InputError(f"unknown search {options['search']!r}; expected one of "
                             f"{', '.join(SEARCHES)}", field=f"--option {cls.name}.search")
        if options.get("symmetries", 8) not in (1, 8):
            raise InputError("symmetries must be 1 or 8", field=f"--option {cls.name}.symmetries")
        if options.get("candidates", 0) < 0:
            raise InputError("candidates must be >= 0 (0: all devices)",
                             field=f"--option {cls.name}.candidates")

    def candidates(self, blob: dict[str, Any]) -> int:
        """Devices each UAV reads (0: all): the option, else the training maximum."""
        if "candidates" in self.options:
            return int(self.options["candidates"])
        from aoibench.drl.data import trained_candidates

        return trained_candidates(blob.get("run", {}).get("distribution", {}))

    def checkpoint_path(self) -> Path:
        return Path(self.options.get("checkpoint") or SHIPPED)

    @classmethod
    def input_files(cls, options: dict[str, Any]) -> list[Path]:
        """The checkpoint: its bytes key the cell, so a retrained policy reruns its cells
        while an edit elsewhere in the package does not force a retrain."""
        return [Path(options.get("checkpoint") or SHIPPED)]

    def memory_mb(self, inst: Instance) -> float | None:
        """`aoibench.solvers.drl_base.BASE_MB` (the interpreter with torch) plus
        `memory_bytes` of this search, in MB. Candidates: the option, else the most devices
        the shipped policy trained on (`CANDIDATES`); the width: the checkpoint's once read."""
        from aoibench.drl.data import CANDIDATES
        from aoibench.solvers.drl_base import BASE_MB, MB

        search = self.options.get("search", "sample")
        views = int(self.options.get("symmetries", 8)) if search != "greedy" else 1
        k = int(self.options.get("candidates", CANDIDATES)) or None
        path = str(self.checkpoint_path().resolve())
        need = memory_bytes(inst, views=views, sampled=search == "sample", candidates=k,
                            hidden=_WIDTH.get(path, HIDDEN))
        return BASE_MB + need / MB

    def applicable(self, inst: Instance) -> str | None:
        """No checkpoint file, or an estimated peak memory over the cell's limit (`n/a` with
        the estimate, as the other DRL solvers: `aoibench.solvers.drl_base.cell_memory_mb`)."""
        from aoibench.solvers.base import memory_refusal
        from aoibench.solvers.drl_base import cell_memory_mb

        path = self.checkpoint_path()
        if not path.is_file():
            return f"no checkpoint at {path} (train one: make train-general)"
        return memory_refusal(self, inst, cell_memory_mb())

    def warm_up(self) -> None:
        """Torch at one thread (before any op: a pool started before the harness forks a cell
        hangs it), the decoding modules, the checkpoint read into `_load`'s cache (the forked
        cells find it there) and one greedy and one sampled play of a made-up 5x5 instance
        through the network and the symmetry mapping, so the first forward's one-off costs are
        paid too. Nothing here sees the cell's instance. Without a checkpoint file it loads
        nothing (`applicable` makes every cell `n/a`, saying why)."""
        import torch

        torch.set_num_threads(1)
        from aoibench.drl.decode import play
        from aoibench.problem import initial_state, parse_instance, weighted_aoi_batch
        from aoibench.problem.anytime import AnytimeTrace  # noqa: F401 - the solve's imports
        from aoibench.problem.geometry import cover_geometry
        from aoibench.problem.symmetry import map_instance, unmap_moves

        path = self.checkpoint_path()
        if not path.is_file():
            return
        net, blob = _load(str(path.resolve()), path.stat().st_mtime_ns)
        toy = parse_instance({"name": "warm-up", "grid": {"size": 5}, "horizon": 4,
                              "uav": {"count": 2}, "devices": {"count": 3, "seed": 0}})
        k = self.candidates(blob)
        k = k if k and k < toy.n_devices else None
        views = [toy, map_instance(toy, 1)]
        for view in views:
            cover_geometry(view)
        rng = np.random.default_rng(0)
        for sampled, copies in ((False, 1), (True, 2)):
            plans = play(views, [initial_state(v, copies) for v in views], net,
                         rng if sampled else None, candidates=k,
                         sequential=bool(self.options.get("sequential", True)))
            if plans is not None:  # always, without a deadline
                weighted_aoi_batch(toy, unmap_moves(plans[1][0], 1), plans[1][1])

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        t0 = time.perf_counter()  # the cell's clock (warm_up ran before it, if at all)
        import torch

        from aoibench.drl.decode import play
        from aoibench.problem import initial_state, weighted_aoi_batch
        from aoibench.problem.anytime import AnytimeTrace
        from aoibench.problem.geometry import cover_geometry
        from aoibench.problem.symmetry import map_instance, unmap_moves

        trace = AnytimeTrace(inst, self.name, t0=t0)
        budget = float(time_limit_s) if time_limit_s else DEFAULT_BUDGET_S
        deadline = t0 + max(0.9 * budget - 0.05, 0.0)
        path = self.checkpoint_path()
        net, blob = _load(str(path.resolve()), path.stat().st_mtime_ns)
        search = self.options.get("search", "sample")
        k = self.candidates(blob)
        k = k if k and k < inst.n_devices else None
        sequential = bool(self.options.get("sequential", True))
        n_sym = int(self.options.get("symmetries", 8)) if search != "greedy" else 1
        rng = np.random.default_rng(seed)
        best: dict[str, Any] = {"score": np.inf}
        rounds = {"greedy": 0, "symmetry": 0, "sample": 0}
        decoded = 1  # symmetries whose greedy plan was played (the identity's always is)
        plans_tried = 0
        round_s: list[float] = []
        played: dict[str, Any] = {}
        views: dict[int, Instance] = {}

        def consider(moves: np.ndarray, sched: np.ndarray, wa: np.ndarray | None) -> None:
            """Keep the best of plans [B, T, U] of the original instance; `wa` is their
            weighted AoI when they were played on it (else they are re-simulated here)."""
            nonlocal plans_tried
            if wa is None:
                wa = weighted_aoi_batch(inst, moves, sched)  # no [B, T, D] trajectory
            k = int(np.argmin(wa))
            plans_tried += len(wa)
            if wa[k] < best["score"] - 1e-12:
                best.update(score=float(wa[k]), moves=moves[k], sched=sched[k])
                trace.record_plan(moves[k], sched[k], float(wa[k]))

        def run(syms: list[int], copies: int, sampled: bool, hard: float, abort: bool = True
                ) -> float | None:
            """Play `copies` rollouts of each symmetry; return the seconds it took (None: the
            round passed `hard` and was dropped)."""
            start = time.perf_counter()
            # Each mapped instance is built once per solve: its tables and cover geometry
            # (seconds on a city grid) then serve every later round. The clock is read
            # between builds, so a round that cannot fit stops within one build of `hard`.
            for g in syms:
                if g not in views:
                    if abort and time.perf_counter() > hard:
                        return None
                    views[g] = map_instance(inst, g)
                    views[g].tables  # noqa: B018 (built here, where the clock is read)
                    cover_geometry(views[g])
            mapped = [views[g] for g in syms]
            states = [initial_state(m, copies) for m in mapped]
            plans = play(mapped, states, net, rng if sampled else None, deadline=hard,
                         stats=played, abort=abort, candidates=k, sequential=sequential)
            if plans is None:
                return None
            for (m, w, wa), g in zip(plans, syms, strict=True):
                # A plan played on a mapped instance is mapped back and re-simulated here.
                consider(unmap_moves(m, g), w, wa if g == 0 else None)
            return time.perf_counter() - start

        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # one core per solve; small nets gain nothing from more
        try:
            # Round 0, always: the greedy plan of the instance itself. Once the slots left could
            # not all be hovered by 80 % of the budget, the UAVs hover for them (status
            # `timeout`), so a plan, tail included, is back in time.
            # Later rounds start only when the last round's time, scaled by the instances they
            # play, still fits, and one that runs past 90 % is dropped.
            one = run([0], 1, False, hard=t0 + 0.8 * budget, abort=False)
            rounds["greedy"] += 1
            round_s.append(one)
            stopped_at = played.get("stopped_at")
            drop = t0 + 0.9 * budget
            # A mapped instance in one batch costs about 0.6 greedy rounds (seven cost about
            # four): the symmetry round plays as many of the seven as fit (a long horizon's
            # greedy round at a 1 s limit leaves room for a few, not all). A guess that is too
            # low only costs a dropped round.
            fit = int((deadline - time.perf_counter()) / max(0.6 * one, 1e-9))
            views_left = min(n_sym - 1, fit)
            if stopped_at is None and views_left >= 1:
                took = run(list(range(1, views_left + 1)), 1, False, hard=drop)
                if took is not None:
                    round_s.append(took)
                    rounds["symmetry"] += 1
                    decoded += views_left
            if search == "sample" and stopped_at is None and decoded == n_sym:
                # Copies per symmetry start small and double while a round takes under a
                # quarter of the time left (the token budget caps memory on big instances).
                size = inst.n_uav * max(k or inst.n_devices, 1)
                cap = max(1, min(64, TOKEN_BUDGET // (size * n_sym)))
                copies = min(2, cap)
                guess = max(round_s) * n_sym / max(n_sym - 1, 1)
                while time.perf_counter() + guess < deadline:
                    took = run(list(range(n_sym)), copies, True, hard=drop)
                    if took is None:
                        break
                    round_s.append(took)
                    rounds["sample"] += 1
                    grow = 2 if 4 * took < deadline - time.perf_counter() else 1
                    grow = min(grow, cap // copies) or 1
                    copies *= grow
                    guess = 0.9 * took * grow
        finally:
            torch.set_num_threads(threads)
        msg = out_of_distribution(inst, blob.get("run", {}).get("distribution", {}))
        meta = {
            "checkpoint": str(path), "search": search, "symmetries": n_sym,
            "candidates": k or inst.n_devices, "sequential": sequential,
            "rounds": rounds, "symmetries_decoded": decoded, "plans_tried": plans_tried,
            "round_s": [round(x, 3) for x in round_s],
            "learned": "moves (schedule: covered device of max theta*A)",
            "pretrained": True,  # reports: no training on this instance
            "checkpoint_env_steps": blob["stats"].get("env_steps"),
            "checkpoint_train_s": round(float(blob["stats"].get("train_s", 0.0)), 1),
            "distribution": blob.get("distribution"),
            "out_of_distribution": bool(msg),
        }
        notes = []
        if stopped_at is not None:
            meta["stopped_at_slot"] = int(stopped_at)
            notes.append(f"time limit reached at slot {stopped_at + 1} of {inst.horizon}: the "
                         f"UAVs hover from there")
        if msg:
            notes.append("out of distribution: " + "; ".join(msg))
        if notes:
            meta["message"] = "; ".join(notes)
        return SolveResult(make_plan(inst, self.name, best["moves"], best["sched"]),
                           status="timeout" if stopped_at is not None else "feasible",
                           meta=meta, anytime=trace.points())
