"""How far is the fleet bound's subgradient from the exact Lagrangian dual of relaxation F?

(and, with `--cuts`, the window bound's from the dual of F plus its window cuts)

`aoibench.problem.bounds.fleet_bound` maximises L_F(mu) by projected subgradient steps. The
maximum itself, max_mu L_F(mu), is the value of F's Dantzig-Wolfe master LP: one convexity row
per device over its delivery-set columns (cost theta_d F-cost(S)), one row per start group
(at most its UAV count) over path columns, and a linking row "delivered <= collected" per
(device, slot) that F allows. This script runs the same subgradient ascent, keeps every
delivery set and path it prices as a column, and then generates columns on that master with
HiGHS (pricing = the same two subproblems at the master's duals, smoothed towards the best
multipliers so far) for `--cg-seconds`. It prints, per instance:

- `subgradient`: the fleet bound's value (what the library records, same steps);
- `dual_lb`: the best L_F seen over both phases (a valid bound, weak duality);
- `master`: the restricted master's LP value, which is >= the LP optimum = max_mu L_F(mu)
  (fewer columns can only raise a minimum), so the exact dual lies in [dual_lb, master];
- `best_known / master`: the certified gap that would remain even with the dual solved
  exactly: what is left is the relaxation's, not the ascent's.

    .venv/bin/python benchmarks/bound_dual.py --set uav-mixed-test --worst 6 --cg-seconds 60
    .venv/bin/python benchmarks/bound_dual.py --cuts --worst 6 --cg-seconds 90  # F + cuts
    .venv/bin/python benchmarks/bound_dual.py --cuts --instances uav-mixed-test-000111 \
        --cg-seconds 300

With `--cuts` the same bracket is computed for relaxation F plus the window bound's cuts
(`window_interval`): is what is left of the window bound's gap its ascent's or its cuts'?

A quality figure, not a timing: it may run on a loaded machine (the master's progress in
`--cg-seconds` is then smaller and the interval wider, never wrong).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import add_allow_load, start_guard  # noqa: E402

from aoibench.library import load_set  # noqa: E402
from aoibench.problem.bounds import (  # noqa: E402
    FLEET_STEPS,
    STALL_STEPS,
    FleetData,
    _device_subproblem,
    _schedule_value,
    _segment_cost,
    fleet_data,
)


def group_paths(fd: FleetData, lam: np.ndarray) -> list[tuple[float, list[tuple[int, int]]]]:
    """Per start group: the best path's reward under rewards lam[d, t] and its (device, slot)
    deliveries (the backward DP of `bounds._uav_subproblem`, traced once per group)."""
    d = lam.shape[0]
    nc = fd.cover_idx.shape[0]
    tm, ta = fd.t_deliver, fd.t_active
    reward = np.zeros((tm + 1, nc))
    best_dev = np.full((tm + 1, nc), d, dtype=np.int64)
    if tm >= 1 and fd.useful.size:
        idx = fd.cover_idx[fd.useful]
        padded = np.vstack([lam[:, : tm + 1], np.zeros((1, tm + 1))])
        r = padded[:, 1: tm + 1][idx]
        k = r.argmax(axis=1)
        reward[1:, fd.useful] = np.take_along_axis(r, k[:, None, :], axis=1)[:, 0, :].T
        best_dev[1:, fd.useful] = np.take_along_axis(idx, k, axis=1).T
        slots = np.arange(tm + 1)[:, None]
        reward = np.where((slots >= 1) & (slots <= fd.last_deliver[None, :]), reward, 0.0)
    values = np.zeros((ta + 2, nc))
    for t in range(ta, 0, -1):
        cont = np.maximum(values[t + 1][fd.move_next].max(axis=1), 0.0)
        values[t] = np.where(t <= fd.last_active, (reward[t] if t <= tm else 0.0) + cont,
                             -np.inf)
    out = []
    for start in fd.starts:
        c, got = int(start), []
        if ta < 1 or not math.isfinite(values[1, c]):
            out.append((0.0, got))
            continue
        worth = float(values[1, c])
        for t in range(1, ta + 1):
            if t <= tm and reward[t, c] > 0:
                got.append((int(best_dev[t, c]), t))
            nxt = values[t + 1][fd.move_next[c]]
            if not nxt.max() > 0.0:
                break
            c = int(fd.move_next[c, int(nxt.argmax())])
        out.append((worth, got))
    return out


def link_rows(ok: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (device, slot) pairs F allows, and link[d, t]: the master row of each (-1: none)."""
    dd, tt = np.nonzero(ok)
    link = np.full(ok.shape, -1, dtype=np.int64)
    link[dd, tt] = np.arange(len(dd))
    return dd, tt, link


def new_master(nl: int, nd: int, counts: np.ndarray):
    """F's master before any column: nl linking rows "delivered <= collected" (<= 0), one
    convexity row per device (= 1), one row per start group (<= its UAV count)."""
    import highspy

    inf = highspy.kHighsInf
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    ng = len(counts)
    lower = np.concatenate([np.full(nl, -inf), np.ones(nd), np.full(ng, -inf)])
    upper = np.concatenate([np.zeros(nl), np.ones(nd), counts])
    none_i, none_f = np.array([], np.int32), np.array([], np.float64)
    h.addRows(len(lower), lower, upper, 0, none_i, none_i, none_f)
    return h


def dual_interval(inst, cg_seconds: float) -> dict[str, float]:
    import highspy

    horizon, amax = inst.horizon, inst.aoi_max
    fd = fleet_data(inst)
    theta = np.asarray(inst.weights, dtype=np.float64)
    nd = len(theta)
    seg = _segment_cost(horizon, amax)
    ok = fd.device_ok
    dd, tt, link = link_rows(ok)
    nl = len(dd)
    counts = fd.start_count.astype(np.float64)

    def lagrangian(mu):
        dev, x = _device_subproblem(theta, mu, ok, seg, horizon, amax)
        paths = group_paths(fd, mu)
        return float(dev.sum()) - float(counts @ [v for v, _ in paths]), x, paths

    # phase 1: the fleet bound's ascent (same rule as bounds.fleet_bound), keeping columns
    patterns, routes = set(), set()
    mu = np.zeros((nd, horizon))
    best, best_mu, beta, stall, upper, history = -math.inf, mu, 1.0, 0, math.inf, []
    for _ in range(FLEET_STEPS):
        value, x, paths = lagrangian(mu)
        z = np.zeros((nd, horizon))
        for n, (_, got) in zip(counts, paths, strict=True):
            for d, t in got:
                z[d, t] += n
        patterns.update((d, tuple(np.flatnonzero(x[d] > 0))) for d in range(nd))
        routes.update((g, tuple(got)) for g, (_, got) in enumerate(paths))
        upper = min(upper, _schedule_value(theta, z > 0, amax))
        if best == -math.inf or value > best + 1e-9 * max(1.0, abs(best)):
            best, best_mu, stall = value, mu, 0
        else:
            stall += 1
            if stall >= 10:
                beta, stall = beta * 0.7, 0
        history.append(best)
        if best >= upper - 1e-9 * max(1.0, abs(upper)):
            break
        if len(history) > STALL_STEPS and best - history[-STALL_STEPS] <= 1e-5 * max(1, best):
            break
        sub = x - z
        sub = np.where((mu <= 0) & (sub < 0), 0.0, sub)
        sub[~ok] = 0.0
        norm = float((sub * sub).sum())
        if norm == 0 or beta < 1e-6:
            break
        goal = min(best * 1.05 + 1.0, upper)
        mu = np.maximum(0.0, mu + beta * (goal - value) / norm * sub)
    subgradient = best

    # phase 2: the master LP over those columns, and column generation on it
    inf = highspy.kHighsInf
    h = new_master(nl, nd, counts)

    def set_cost(slots) -> float:
        s = np.concatenate([[0], np.sort(np.asarray(slots, np.int64)), [horizon]])
        return float(seg[np.diff(s)].sum())

    def add_pattern(d, slots) -> None:  # delivery set S of device d: +1 on its links
        slots = np.asarray(slots, np.int64)
        rows = np.concatenate([link[d, slots], [nl + d]]).astype(np.int32)
        h.addCol(theta[d] * set_cost(slots), 0.0, inf, len(rows), rows, np.ones(len(rows)))

    def add_route(g, got) -> None:  # a path of group g: -1 on what it collects
        rows = np.array([link[d, t] for d, t in got] + [nl + nd + g], np.int32)
        h.addCol(0.0, 0.0, inf, len(rows), rows, np.array([-1.0] * len(got) + [1.0]))

    for d in range(nd):
        add_pattern(d, [])  # never delivered: the master is always feasible
    for d, slots in patterns:
        add_pattern(d, slots)
    for g, got in routes:
        add_route(g, got)
    t0, master, rounds = time.perf_counter(), math.nan, 0
    while time.perf_counter() - t0 < cg_seconds:
        rounds += 1
        h.run()
        master = h.getInfo().objective_function_value
        dual = np.asarray(h.getSolution().row_dual)
        mu_m = np.zeros((nd, horizon))
        mu_m[dd, tt] = np.maximum(0.0, -dual[:nl])
        alpha, beta_g = dual[nl: nl + nd], dual[nl + nd:]
        added, tol = 0, 1e-7 * max(1.0, abs(master))
        for w in (0.7, 0.0):  # smoothed duals first (Wentges), the master's own if that adds none
            value, x, paths = lagrangian(w * best_mu + (1 - w) * mu_m)
            if value > best:
                best, best_mu = value, w * best_mu + (1 - w) * mu_m
            for d in range(nd):
                slots = np.flatnonzero(x[d] > 0)
                if theta[d] * set_cost(slots) + mu_m[d, slots].sum() - alpha[d] < -tol:
                    add_pattern(d, slots)
                    added += 1
            for g, (_, got) in enumerate(paths):
                if -beta_g[g] - sum(mu_m[d, t] for d, t in got) < -tol:
                    add_route(g, got)
                    added += 1
            if added:
                break
        if not added or master - best <= 1e-6 * abs(master):
            break  # no column prices out: the master is optimal, the dual solved
    return {"subgradient": subgradient / horizon, "dual_lb": best / horizon,
            "master": master / horizon, "rounds": rounds,
            "cg_s": round(time.perf_counter() - t0, 1)}


def window_interval(entry, cg_seconds: float, fleet_seconds: float) -> dict[str, float]:
    """The same bracket for relaxation F plus the window cuts (`aoibench.problem.windowbound`):
    the master gains a row per cut (Q, W), sum_{d in Q} y_{d,W} <= U m(Q, w), where y_{d,W}
    is 1 for a delivery set with a delivery in W; the rows are separated from the master's
    primal (at most `CUT_ROWS` a round), and the pricing is the window bound's two
    subproblems (`_window_dp` with the rows' duals as credits, the UAV paths). Columns come
    from F's ascent (`fleet_seconds`, the window bound's first phase, from 0), the pricing and
    the entry's best-known plan (a plan is a point of F with every cut satisfied). The master
    value is >= the LP optimum of F plus every cut only when the last round separated no cut
    (`complete`); the best L seen is a valid bound whatever happens."""
    import highspy

    from aoibench.problem.simulator import simulate_batch
    from aoibench.problem.windowbound import _credits, _window_dp, ascent, make_cuts

    inst = entry.instance
    horizon = inst.horizon
    fd = fleet_data(inst)
    theta = np.asarray(inst.weights, dtype=np.float64)
    nd, u = len(theta), inst.n_uav
    seg = _segment_cost(horizon, inst.aoi_max)
    ok = fd.device_ok
    dd, tt, link = link_rows(ok)
    nl = len(dd)
    counts = fd.start_count.astype(np.float64)
    cuts = make_cuts(inst)
    rhs = u * cuts.cap.astype(np.float64)

    def lagrangian(mu, nu):
        credit = _credits(cuts, nu, nd, horizon)
        g0, x = _window_dp(theta, np.where(ok, mu, np.inf), seg, credit, horizon)
        paths = group_paths(fd, mu)
        value = (float((g0 + credit[:, 0, horizon]).sum()) - float((rhs[:, None] * nu).sum())
                 - float(counts @ [v for v, _ in paths]))
        return value, x, paths

    f = ascent(inst, fd, None, np.zeros((nd, horizon)), fleet_seconds, FLEET_STEPS)
    inf = highspy.kHighsInf
    h = new_master(nl, nd, counts)
    seen: set = set()
    dev_col, dev_of, dev_cs = [], [], []  # the delivery-set columns: index, device, prefix sums
    row_k, row_a, row_i = [], [], []  # the cut rows in the master: cut, window start, row
    ncol = [0]

    def add_pattern(d, slots) -> bool:
        slots = np.sort(np.asarray(slots, np.int64))
        if (d, tuple(slots)) in seen:
            return False
        seen.add((d, tuple(slots)))
        cs = np.zeros(horizon + 1, np.int64)
        np.add.at(cs, slots + 1, 1)
        cs = np.cumsum(cs)  # cs[t]: deliveries in slots < t
        rows = [link[d, slots], [nl + d]]
        if row_k:
            k, a = np.asarray(row_k), np.asarray(row_a)
            hit = cuts.member[k, d] & (cs[a + cuts.width[k]] - cs[a] > 0)
            rows.append(np.asarray(row_i)[hit])
        rows = np.concatenate(rows).astype(np.int32)
        cost = theta[d] * float(seg[np.diff(np.concatenate([[0], slots, [horizon]]))].sum())
        h.addCol(cost, 0.0, inf, len(rows), rows, np.ones(len(rows)))
        dev_col.append(ncol[0])
        dev_of.append(d)
        dev_cs.append(cs)
        ncol[0] += 1
        return True

    def add_route(g, got) -> bool:
        if (-1 - g, tuple(got)) in seen:
            return False
        seen.add((-1 - g, tuple(got)))
        rows = np.array([link[d, t] for d, t in got] + [nl + nd + g], np.int32)
        h.addCol(0.0, 0.0, inf, len(rows), rows, np.array([-1.0] * len(got) + [1.0]))
        ncol[0] += 1
        return True

    def add_priced(x, paths) -> int:
        n = sum(add_pattern(d, np.flatnonzero(x[d])) for d in range(nd))
        return n + sum(add_route(g, got) for g, (_, got) in enumerate(paths))

    for d in range(nd):
        add_pattern(d, [])  # never delivered: the master is always feasible
    if entry.best is not None:  # the best-known plan's deliveries and paths
        tr = simulate_batch(inst, entry.best.moves[None], entry.best.schedule[None])
        start = np.asarray(inst.tables.start_cell)
        for v in range(u):
            w, off = tr.schedule[0][:, v], tr.out_of_coverage[0][:, v]
            got = [(int(w[t - 1]) - 1, t) for t in range(1, horizon)
                   if w[t - 1] > 0 and not off[t - 1] and ok[w[t - 1] - 1, t]]
            add_route(int(np.flatnonzero(fd.starts == start[v])[0]), got)
        for d in range(nd):
            add_pattern(d, [t for t in range(1, horizon) if tr.delivered[0][t - 1, d] and ok[d, t]])
    centre = (f.mult, np.zeros((cuts.size, horizon + 1)))
    best, x, paths = lagrangian(*centre)
    add_priced(x, paths)
    t0, master, rounds, complete = time.perf_counter(), math.nan, 0, False
    while time.perf_counter() - t0 < cg_seconds:
        rounds += 1
        h.run()
        master = h.getInfo().objective_function_value
        sol = h.getSolution()
        dual, value = np.asarray(sol.row_dual), np.asarray(sol.col_value)
        mu_m = np.zeros((nd, horizon))
        mu_m[dd, tt] = np.maximum(0.0, -dual[:nl])
        nu_m = np.zeros((cuts.size, horizon + 1))
        if row_k:
            nu_m[np.asarray(row_k), np.asarray(row_a)] = np.maximum(0.0, -dual[row_i])
        new_rows = separate(cuts, rhs, horizon, nd, np.asarray(dev_of),
                            np.stack(dev_cs), value[np.asarray(dev_col)],
                            set(zip(row_k, row_a, strict=True)))
        for k, a in new_rows:
            w = cuts.width[k]
            cs = np.stack(dev_cs)
            hit = cuts.member[k, np.asarray(dev_of)] & (cs[:, a + w] - cs[:, a] > 0)
            idx = np.asarray(dev_col)[hit].astype(np.int32)
            row_i.append(h.getNumRow())
            row_k.append(k)
            row_a.append(a)
            h.addRow(-inf, float(rhs[k]), len(idx), idx, np.ones(len(idx)))
        added = 0
        for w in (0.7, 0.0):  # smoothed duals first (Wentges), the master's own if that adds none
            mu_p, nu_p = (w * centre[0] + (1 - w) * mu_m, w * centre[1] + (1 - w) * nu_m)
            val, x, paths = lagrangian(mu_p, nu_p)
            if val > best:
                best, centre = val, (mu_p, nu_p)
            added = add_priced(x, paths)
            if added:
                break
        if not added and not new_rows:
            complete = True
            break  # nothing prices out, no cut is violated: the master is the LP optimum
        if not new_rows and master - best <= 1e-6 * abs(master):
            complete = True
            break
    return {"subgradient": f.value / horizon, "dual_lb": best / horizon,
            "master": master / horizon, "rounds": rounds, "complete": complete,
            "cut_rows": len(row_k), "cg_s": round(time.perf_counter() - t0, 1)}


#: Most cut rows one round of `window_interval` adds (the most violated first).
CUT_ROWS = 300


def separate(cuts, rhs, horizon: int, nd: int, dev_of: np.ndarray, cs: np.ndarray,
             weight: np.ndarray, have: set) -> list[tuple[int, int]]:
    """The cut rows (k, a) the master's primal violates, not yet in the master, most violated
    first: y_{d,W} of the primal is the weight of d's delivery sets with a delivery in W."""
    keep = weight > 1e-9
    cs, dev_of, weight = cs[keep], dev_of[keep], weight[keep]
    found = []
    for w in np.unique(cuts.width):
        ks = np.flatnonzero(cuts.width == w)
        a = np.arange(1, horizon - w + 1)
        if a.size == 0:
            continue
        y = np.zeros((nd, a.size))
        np.add.at(y, dev_of, (cs[:, a + w] - cs[:, a] > 0) * weight[:, None])
        over = cuts.member[ks].astype(np.float64) @ y - rhs[ks][:, None]
        for i, j in zip(*np.nonzero(over > 1e-6), strict=True):
            if (int(ks[i]), int(a[j])) not in have:
                found.append((float(over[i, j]), int(ks[i]), int(a[j])))
    found.sort(reverse=True)
    return [(k, a) for _, k, a in found[:CUT_ROWS]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="uav-mixed-test")
    ap.add_argument("--worst", type=int, default=6, help="the entries of largest certified gap")
    ap.add_argument("--near-median", type=int, default=0,
                    help="instead, this many entries around the set's median certified gap")
    ap.add_argument("--instances", help="instead, these entries (comma-separated names)")
    ap.add_argument("--cg-seconds", type=float, default=60.0)
    ap.add_argument("--cuts", action="store_true",
                    help="bracket the dual of F plus the window cuts instead of F's")
    ap.add_argument("--fleet-seconds", type=float, default=10.0,
                    help="with --cuts: F's ascent before the column generation")
    add_allow_load(ap)
    args = ap.parse_args()
    start_guard(args)
    s = load_set(args.set)
    entries = sorted((e for e in s.entries if e.best is not None and e.bound is not None),
                     key=lambda e: -e.certified_gap)
    if args.instances:
        names = args.instances.split(",")
        entries = [e for e in entries if e.name in names]
        missing = set(names) - {e.name for e in entries}
        if missing:
            ap.error(f"--instances: not in {args.set}: {', '.join(sorted(missing))}")
    elif args.near_median:
        mid = len(entries) // 2
        entries = entries[max(0, mid - args.near_median // 2):][: args.near_median]
    else:
        entries = entries[: args.worst]
    if args.cuts:
        print("instance | best-known | library bound | F's ascent | dual of F + cuts in | "
              "best-known / master")
        for e in entries:
            r = window_interval(e, args.cg_seconds, args.fleet_seconds)
            print(f"{e.name} | {e.best.weighted_aoi:.2f} | {e.bound.weighted_aoi:.2f} "
                  f"({e.bound.method}) | {r['subgradient']:.2f} | [{r['dual_lb']:.2f}, "
                  f"{r['master']:.2f}] ({r['rounds']} rounds, {r['cut_rows']} cut rows, "
                  f"{r['cg_s']} s, {'complete' if r['complete'] else 'cut by its clock'}) | "
                  f"{e.best.weighted_aoi / r['master']:.3f}", flush=True)
        return
    print("instance | best-known | library bound | subgradient | exact dual in | "
          "best-known / master")
    for e in entries:
        r = dual_interval(e.instance, args.cg_seconds)
        print(f"{e.name} | {e.best.weighted_aoi:.2f} | {e.bound.weighted_aoi:.2f} "
              f"({e.bound.method}) | {r['subgradient']:.2f} | [{r['dual_lb']:.2f}, "
              f"{r['master']:.2f}] ({r['rounds']} rounds, {r['cg_s']} s) | "
              f"{e.best.weighted_aoi / r['master']:.3f}", flush=True)


if __name__ == "__main__":
    main()
