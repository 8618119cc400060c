"""`dp`: exact finite-horizon dynamic programming over the full state of P1.

State at the start of slot t: every UAV's (cell, battery, mode) and every device's age. The
value V_t(s) = sum_d theta_d A_d(t) + min_a V_{t+1}(step(s, a)), with V_{T+1} = 0, is the least
weighted AoI still to come; V_1(initial) / T is the optimum of P1.

The DP is built on the batched simulator and nowhere re-states the rules:
1. Forward: expand a whole layer at once. First, one `step` call over (states x single
   actions) gives, for every state and UAV, the classes of actions with the same effect on
   that UAV (next cell, battery, mode, device delivered): a clipped move equals hovering, a
   schedule that delivers nothing equals none when the relay adds no quantum, a landed UAV's
   actions are all alike. A joint successor depends only on the tuple of per-UAV effects, so
   one action per class (its lowest) loses no successor. Then the batch is (states x joint
   combinations of classes); one `step` call gives every successor. Each successor is packed
   into one int64 key (mixed radix over cells, batteries, modes, ages) and `np.unique` merges
   identical successors, so the next layer holds each reachable state once; per state, the
   lowest joint action reaching a successor is kept.
2. Backward induction over the stored layers.
3. Forward extraction of the argmin plan; ties go to the lowest joint action index (joint index
   = mixed radix of per-UAV indices v*(D+1) + w, UAV 0 most significant), so the plan is
   deterministic.
The last slot T is not expanded: no action in it changes a counted age, so V_T(s) is its
weighted age and the plan takes action 0 (hover, no schedule).

The DP refuses (NotApplicable) what it cannot finish:
- at once, when a cheap upper bound of a layer's size is over `max_bound`: the product over
  UAVs of each UAV's own reachable (cell, battery, mode) set at slot t (found alone with the
  simulator; UAVs interact only through deliveries) times prod_d min(t, A_max) age values;
- during expansion, when a layer holds more than `max_states` distinct states, or all layers
  together more than `max_edges` distinct transitions (memory);
- when the time limit runs out before the last layer is expanded (a DP has no incumbent).
"""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np

from aoibench.problem import Instance, SimState, initial_state, make_plan, step
from aoibench.solvers.base import NotApplicable, Solver, SolveResult

TIE_TOL = 1e-9  # relative tolerance under which two values count as a tie (float sums)


def _single_actions(inst: Instance) -> tuple[np.ndarray, np.ndarray]:
    """Per-UAV actions, index v*(D+1) + w: arrays of moves and schedules."""
    v, w = np.meshgrid(
        np.arange(inst.directions), np.arange(inst.n_devices + 1), indexing="ij"
    )
    return v.ravel(), w.ravel()


def per_uav_reach(inst: Instance, max_bound: float) -> tuple[list[int], bool]:
    """Sizes of the cheap upper bound of every layer (slots 1..T), and whether it stopped early
    because a layer's bound went over `max_bound`.

    Each UAV's own (cell, battery, mode) set is grown with `step` alone (all columns of the
    batch carry the same UAV's states: columns are independent in `step` except for
    deliveries, which do not change a UAV's own state). The schedule only matters for the
    relay cost, which does not depend on the device, so w in {0, 1} covers it.
    """
    tb = inst.tables
    u_n, d = inst.n_uav, inst.n_devices
    moves = np.arange(inst.directions)
    scheds = np.array([0, 1]) if d else np.array([0])
    mv, sw = (a.ravel() for a in np.meshgrid(moves, scheds, indexing="ij"))
    reach = [
        np.array([[tb.start_cell[u], inst.quanta, 0]], dtype=np.int64) for u in range(u_n)
    ]
    sizes: list[int] = []
    for t in range(1, inst.horizon + 1):
        ages = float(np.prod([min(t, inst.aoi_max)] * d)) if d else 1.0
        size = float(np.prod([len(r) for r in reach])) * ages
        sizes.append(int(min(size, 2**62)))
        if size > max_bound:
            return sizes, True
        if t == inst.horizon:
            break
        for u in range(u_n):
            r = reach[u]
            b = len(r) * len(mv)
            rep = np.repeat(r, len(mv), axis=0)
            state = SimState(
                pos=np.repeat(rep[:, :1], u_n, axis=1),
                energy=np.repeat(rep[:, 1:2], u_n, axis=1),
                mode=np.repeat(rep[:, 2:3], u_n, axis=1).astype(np.int8),
                age=np.ones((b, d), dtype=np.int64),
                t=t,
            )
            m = np.repeat(np.tile(mv, len(r))[:, None], u_n, axis=1)
            w = np.repeat(np.tile(sw, len(r))[:, None], u_n, axis=1)
            nxt, _ = step(inst, state, m, w)
            rows = np.stack([nxt.pos[:, 0], nxt.energy[:, 0], nxt.mode[:, 0]], axis=1)
            reach[u] = np.unique(rows, axis=0)
    return sizes, False


class _Codec:
    """Packs a batch of states into int64 keys (mixed radix) and back."""

    def __init__(self, inst: Instance) -> None:
        u, d = inst.n_uav, inst.n_devices
        self.u, self.d = u, d
        self.radix = (
            [inst.n_cells] * u + [inst.quanta + 1] * u + [3] * u + [inst.aoi_max + 1] * d
        )
        total = 1
        for r in self.radix:
            total *= r
        self.total = total
        # Place value of each column (the last column varies fastest).
        place = [1] * len(self.radix)
        for k in range(len(self.radix) - 2, -1, -1):
            place[k] = min(place[k + 1] * self.radix[k + 1], 2**62)
        self.place = np.array(place, dtype=np.int64)

    def encode(self, s: SimState) -> np.ndarray:
        cols = np.concatenate([s.pos, s.energy, s.mode.astype(np.int64), s.age], axis=1)
        return cols @ self.place

    def decode(self, key: np.ndarray, t: int) -> SimState:
        cols = np.empty((len(key), len(self.radix)), dtype=np.int64)
        rest = key.copy()
        for k in range(len(self.radix) - 1, -1, -1):
            rest, cols[:, k] = np.divmod(rest, self.radix[k])
        u, d = self.u, self.d
        return SimState(
            pos=cols[:, :u],
            energy=cols[:, u : 2 * u],
            mode=cols[:, 2 * u : 3 * u].astype(np.int8),
            age=cols[:, 3 * u : 3 * u + d],
            t=t,
        )


class DynamicProgramming(Solver):
    """Exact DP over the full state (cells, batteries, modes, ages); see the module docstring.

    Options: `max_states` (largest layer it expands, default 2e6), `max_bound` (largest cheap
    upper bound of a layer it accepts before starting, default 1e8), `max_edges` (distinct
    transitions it stores over all layers, default 5e7, about 600 MB), `chunk_rows` (rows per
    simulator call, default 2**19).
    """

    name: ClassVar[str] = "dp"
    summary: ClassVar[str] = "exact finite-horizon dynamic programming over the full state"
    family: ClassVar[str] = "classical"
    option_types: ClassVar[dict[str, type | tuple[type, ...]] | None] = {
        "max_states": int, "max_bound": float, "max_edges": int, "chunk_rows": int}

    def __init__(
        self,
        max_states: int = 2_000_000,
        max_bound: float = 1e8,
        max_edges: int = 50_000_000,
        chunk_rows: int = 1 << 19,
    ) -> None:
        super().__init__(max_states=max_states, max_bound=max_bound, max_edges=max_edges,
                         chunk_rows=chunk_rows)
        self.max_states = int(max_states)
        self.max_edges = int(max_edges)
        self.max_bound = float(max_bound)
        self.chunk_rows = int(chunk_rows)

    def applicable(self, inst: Instance) -> str | None:
        sizes, over = per_uav_reach(inst, self.max_bound)
        if over:
            return (
                f"dp: state-count upper bound {sizes[-1]:.3g} at slot {len(sizes)} is over "
                f"the limit max_bound={self.max_bound:.3g}"
            )
        codec = _Codec(inst)
        if codec.total >= 2**62:
            return f"dp: state keys need {codec.total:.3g} values, over the int64 range"
        return None

    def _effect_classes(self, inst: Instance, states: SimState
                        ) -> tuple[np.ndarray, np.ndarray]:
        """For every state and UAV, the lowest single action of each class of actions with the
        same effect on that UAV: (next cell, next battery, next mode, device it delivers).

        A joint successor depends only on the tuple of per-UAV effects (UAVs interact only
        through which devices are delivered), so expanding one action per class loses no
        successor, and the componentwise-lowest actions give the lowest joint index. One
        `step` call applies the same single action to every UAV column at once. Returns
        rep [N, U, E] (classes front-packed, padded with the first) and the class counts [N, U].
        """
        mv, sw = _single_actions(inst)
        s_n, u_n, d = len(mv), inst.n_uav, inst.n_devices
        n = states.batch
        per_chunk = max(1, self.chunk_rows // s_n)
        reps: list[np.ndarray] = []
        counts: list[np.ndarray] = []
        for lo in range(0, n, per_chunk):
            hi = min(lo + per_chunk, n)
            rows = np.repeat(np.arange(lo, hi), s_n)
            batch = SimState(
                pos=states.pos[rows], energy=states.energy[rows], mode=states.mode[rows],
                age=states.age[rows], t=states.t,
            )
            m = np.repeat(np.tile(mv, hi - lo)[:, None], u_n, axis=1)
            w = np.repeat(np.tile(sw, hi - lo)[:, None], u_n, axis=1)
            nxt, info = step(inst, batch, m, w)
            got = np.where(info.out_of_coverage, 0, info.schedule)  # device delivered by u
            code = ((nxt.pos * (inst.quanta + 1) + nxt.energy) * 3 + nxt.mode) * (d + 1) + got
            codes = code.reshape(hi - lo, s_n, u_n).transpose(0, 2, 1)  # [m, U, S]
            order = np.argsort(codes, axis=2, kind="stable")  # stable: lowest action first
            sc = np.take_along_axis(codes, order, axis=2)
            first = np.ones_like(sc, dtype=bool)
            first[:, :, 1:] = sc[:, :, 1:] != sc[:, :, :-1]
            e_n = int(first.sum(axis=2).max())
            # Move the first of each class to the front, keeping action order within the row.
            front = np.argsort(~first, axis=2, kind="stable")[:, :, :e_n]
            rep = np.take_along_axis(order, front, axis=2)
            valid = np.take_along_axis(first, front, axis=2)
            reps.append(np.where(valid, rep, rep[:, :, :1]))
            counts.append(first.sum(axis=2))
        e_max = max(r.shape[2] for r in reps)
        rep = np.concatenate(
            [np.concatenate([r, np.repeat(r[:, :, :1], e_max - r.shape[2], axis=2)], axis=2)
             for r in reps]
        )
        return rep, np.concatenate(counts)

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        t0 = time.perf_counter()
        reason = self.applicable(inst)
        if reason is not None:
            raise NotApplicable(reason)
        codec = _Codec(inst)
        mv, sw = _single_actions(inst)
        u_n = inst.n_uav
        radix = len(mv) ** np.arange(u_n - 1, -1, -1)  # joint index: UAV 0 most significant
        horizon = inst.horizon
        weights = inst.tables.weights

        # Forward: layers[t-1] = sorted state keys of slot t; edges[t-1] = (parent, child, action).
        layers = [codec.encode(initial_state(inst, 1))]
        n_edges = 0
        edges: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        def check_time(t: int) -> None:
            # Stop at 90% of the limit: the chunk in hand, the layer's merge and the answer
            # still take time, and a solver must be done by its limit.
            if time_limit_s is not None and time.perf_counter() - t0 > 0.9 * time_limit_s:
                raise NotApplicable(
                    f"dp: stopped at its time limit of {time_limit_s:g} s while expanding "
                    f"slot {t} of {horizon} ({len(layers[-1])} states); no plan"
                )

        for t in range(1, horizon):
            check_time(t)
            states = codec.decode(layers[-1], t)
            rep, ncls = self._effect_classes(inst, states)  # lowest action of each class
            per_state = ncls.prod(axis=1)  # joint combinations of classes of each state
            cum = np.cumsum(per_state)
            parents, keys, acts = [], [], []
            lo = 0
            while lo < states.batch:
                check_time(t)  # one slot's layer can take seconds: stop inside it too
                done = int(cum[lo - 1]) if lo else 0
                hi = max(lo + 1, int(np.searchsorted(cum, done + self.chunk_rows, "right")))
                cnt = per_state[lo:hi]
                sidx = np.repeat(np.arange(lo, hi), cnt)
                k = np.arange(len(sidx)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
                # Ragged product: decompose k in the per-state radices of the class counts.
                single = np.empty((len(sidx), u_n), dtype=np.int64)
                for u in range(u_n - 1, -1, -1):
                    nu = ncls[sidx, u]
                    single[:, u] = rep[sidx, u, k % nu]
                    k = k // nu
                joint = single @ radix
                batch = SimState(
                    pos=states.pos[sidx], energy=states.energy[sidx], mode=states.mode[sidx],
                    age=states.age[sidx], t=t,
                )
                nxt, _ = step(inst, batch, mv[single], sw[single])
                key = codec.encode(nxt)
                # Distinct successors of each state, each with the lowest joint action.
                order = np.lexsort((joint, key, sidx))
                sp, sk, sj = sidx[order], key[order], joint[order]
                first = np.r_[True, (sp[1:] != sp[:-1]) | (sk[1:] != sk[:-1])]
                parents.append(sp[first])
                keys.append(sk[first])
                acts.append(sj[first])
                lo = hi
            nxt_keys, child = np.unique(np.concatenate(keys), return_inverse=True)
            if len(nxt_keys) > self.max_states:
                raise NotApplicable(
                    f"dp: slot {t + 1} has {len(nxt_keys)} reachable states, over the limit "
                    f"max_states={self.max_states}"
                )
            layers.append(nxt_keys)
            edges.append((np.concatenate(parents).astype(np.int32),
                          child.ravel().astype(np.int32), np.concatenate(acts).astype(np.int32)))
            n_edges += len(child)
            if n_edges > self.max_edges:
                raise NotApplicable(
                    f"dp: {n_edges} transitions stored by slot {t}, over the limit "
                    f"max_edges={self.max_edges}"
                )

        # Backward induction: V_T = weighted age; V_t = weighted age + min over successors.
        values: list[np.ndarray] = [np.empty(0)] * horizon
        values[horizon - 1] = codec.decode(layers[-1], horizon).age @ weights
        for t in range(horizon - 1, 0, -1):
            parent, child, _ = edges[t - 1]
            starts = np.flatnonzero(np.r_[True, parent[1:] != parent[:-1]])
            best = np.minimum.reduceat(values[t][child], starts)
            values[t - 1] = codec.decode(layers[t - 1], t).age @ weights + best

        # Forward extraction of the argmin plan (ties -> lowest joint action).
        moves = np.zeros((horizon, inst.n_uav), dtype=np.int64)
        sched = np.zeros_like(moves)
        s = 0
        for t in range(1, horizon):
            parent, child, act = edges[t - 1]
            lo, hi = np.searchsorted(parent, [s, s + 1])
            vals = values[t][child[lo:hi]]
            vmin = vals.min()
            tied = vals <= vmin + TIE_TOL * max(1.0, abs(vmin))
            j = lo + int(np.flatnonzero(tied)[np.argmin(act[lo:hi][tied])])
            single = np.array(np.unravel_index(act[j], (len(mv),) * u_n))
            moves[t - 1], sched[t - 1] = mv[single], sw[single]
            s = int(child[j])

        plan = make_plan(inst, self.name, moves, sched)
        meta = {
            "objective": float(values[0][0]) / horizon,
            "bound": float(values[0][0]) / horizon,
            "gap": 0.0,
            "states": int(sum(len(x) for x in layers)),
            "max_layer": int(max(len(x) for x in layers)),
            "joint_actions": int(len(mv) ** u_n),
        }
        return SolveResult(plan, status="optimal", meta=meta)
