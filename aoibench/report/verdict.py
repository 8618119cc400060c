"""The paper's headline claims, checked against the results in numbers.

1. "DQN reduces the average AoI by more than 25% for the 9-direction model with one UAV and 10
   devices" (vs the random walk). Measured: 1 - mean_aoi(dqn) / mean_aoi(rw) on the paper-setting
   instances with 9 directions, U = 1, D = 10 at the radio model's radius.
2. "Up to 50% less energy": the largest reduction of energy spent, 1 - spent(dqn) / spent(rw)
   with spent = battery - mean_final_energy, over the paper-setting instances where both ran;
   also the Fig. 7 reading (DQN 9-direction battery vs RW 5-direction battery after T slots,
   "almost double").

Each is computed for both random-walk readings (max-age and uniform schedules). A claim is
"met" when the measured value reaches the claimed one, "close" within 5 percentage points of
it, "not met" otherwise; and it says so plainly when the DQN or the random walk was not run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aoibench.report.data import DQN, RANDOM_WALKS, Results
from aoibench.report.figures import default_radius, select


@dataclass(frozen=True)
class Claim:
    """One headline claim against one random-walk reading."""

    claim: str
    baseline: str
    measured: float | None  # a share (0.25 = 25%), None when it cannot be computed
    target: float
    verdict: str  # met | close | not met | not run
    detail: str


def _judge(measured: float | None, target: float) -> str:
    if measured is None:
        return "not run"
    if measured >= target:
        return "met"
    if measured >= target - 0.05:
        return "close"
    return "not met"


def _mean(res: Results, names: list[str], solver: str, col: str) -> float | None:
    ok = res.ok()
    g = ok[(ok["solver"] == solver) & ok["instance"].isin(names)]
    return float(g[col].mean()) if len(g) else None


def check_claims(res: Results) -> list[Claim]:
    out: list[Claim] = []
    target = select(res, lambda i: i.directions == 9 and i.n_uav == 1 and i.n_devices == 10
                    and default_radius(i))
    for rw in RANDOM_WALKS:
        claim = "DQN ≥25% lower average AoI than the random walk (9 directions, U = 1, D = 10)"
        if not target:
            out.append(Claim(claim, rw, None, 0.25, "not run",
                             "no instance with 9 directions, 1 UAV, 10 devices in the paper "
                             "setting was run"))
            continue
        d, r = _mean(res, target, DQN, "mean_aoi"), _mean(res, target, rw, "mean_aoi")
        if d is None or r is None:
            who = " and ".join(s for s, v in ((DQN, d), (rw, r)) if v is None)
            out.append(Claim(claim, rw, None, 0.25, "not run",
                             f"{who} has no result on {', '.join(target)}"))
            continue
        red = 1 - d / r
        out.append(Claim(claim, rw, red, 0.25, _judge(red, 0.25),
                         f"mean_aoi dqn {d:.3f} vs {rw} {r:.3f} on {', '.join(target)}: "
                         + (f"{100 * red:.1f}% lower" if red >= 0
                            else f"{-100 * red:.1f}% higher")))

    paper = select(res, lambda i: True)
    for rw in RANDOM_WALKS:
        claim = "DQN spends up to 50% less energy than the random walk"
        best: tuple[float, str] | None = None
        reds = []
        for name in paper:
            inst = res.instances[name]
            d = _mean(res, [name], DQN, "mean_final_energy")
            r = _mean(res, [name], rw, "mean_final_energy")
            if d is None or r is None:
                continue
            spent_d, spent_r = inst.quanta - d, inst.quanta - r
            if spent_r <= 0:
                continue
            red = 1 - spent_d / spent_r
            reds.append(red)
            if best is None or red > best[0]:
                best = (red, name)
        if best is None:
            out.append(Claim(claim, rw, None, 0.5, "not run",
                             f"no paper-setting instance has results of both {DQN} and {rw}"))
            continue
        detail = (f"largest reduction of energy spent {100 * best[0]:.1f}% (on {best[1]}); "
                  f"median {100 * float(np.median(reds)):.1f}% over {len(reds)} instances")
        d9 = _mean(res, select(res, lambda i: i.directions == 9 and i.n_uav == 2
                               and i.n_devices == 5 and default_radius(i)), DQN,
                   "mean_final_energy")
        r5 = _mean(res, select(res, lambda i: i.directions == 5 and i.n_uav == 2
                               and i.n_devices == 5 and default_radius(i)), rw,
                   "mean_final_energy")
        if d9 is not None and r5 is not None and r5 > 0:
            detail += (f"; Fig. 7 reading: final battery of DQN (9 dirs) / {rw} (5 dirs) = "
                       f"{d9 / r5:.2f} (the paper: almost 2)")
        out.append(Claim(claim, rw, best[0], 0.5, _judge(best[0], 0.5), detail))
    return out


def verdict_lines(claims: list[Claim], res: Results) -> list[str]:
    lines = []
    if DQN not in set(res.table["solver"]):
        lines.append("**The DQN was not run**, so neither headline claim can be checked here.")
    for c in claims:
        val = "—" if c.measured is None else f"{100 * c.measured:.1f}%"
        lines.append(f"- **{c.verdict.upper()}** — {c.claim}, vs `{c.baseline}`: measured {val} "
                     f"(claimed {100 * c.target:.0f}%). {c.detail}.")
    return lines
