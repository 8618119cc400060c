"""How the distribution PPO's network decodes plans, in one place for its training rollouts
(`aoibench.drl.ppo_general`) and for the `ppo-general` solver: `play` steps every instance of a
batch to its horizon, one forward of the device-attention network per slot over the tokens of
all of them, each UAV reading its K nearest devices (`features.observe_tokens`), and UAVs that
share a cell, energy and mode choosing in turn (`break_ties`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch

from aoibench.drl.buffers import TokenRollout
from aoibench.drl.features import Tokens, observe_tokens, stack
from aoibench.drl.nets import DeviceAttention
from aoibench.drl.training import gumbel_argmax
from aoibench.problem import FLYING, Instance, SimState, initial_state, step
from aoibench.problem.schedule import schedule_by_index, weighted_age


def choose(logits: torch.Tensor, rng: np.random.Generator | None) -> np.ndarray:
    """Moves [N]: argmax (rng None) or a sample by Gumbel-max with numpy noise; a masked move
    (logit -inf) is never chosen."""
    return gumbel_argmax(torch.log_softmax(logits, dim=1).numpy(), rng)


@dataclass(frozen=True)
class _Rows:
    """Stands in for the tokens of an instance once the deadline has passed (rows only)."""

    rows: int


def tie_rank(state: SimState) -> np.ndarray:
    """[B, U] how many UAVs of lower index in the same copy fly in the same cell, energy and
    mode (0: none). Such UAVs see the same tokens, so one forward gives them the same move;
    returning and landed UAVs are left at 0 (the simulator, not their move, decides)."""
    b, u = state.pos.shape
    rank = np.zeros((b, u), dtype=np.int64)
    flying = state.mode == FLYING
    for a in range(1, u):  # U is small; the copies are vectorised
        same = ((state.pos[:, :a] == state.pos[:, a:a + 1])
                & (state.energy[:, :a] == state.energy[:, a:a + 1]) & flying[:, :a])
        rank[:, a] = np.where(flying[:, a], same.sum(1), 0)
    return rank


def break_ties(inst: Instance, state: SimState, moves: np.ndarray, net: DeviceAttention,
               rng: np.random.Generator | None, candidates: int | None,
               asked: list[tuple[np.ndarray, Tokens, torch.Tensor, torch.Tensor]] | None = None
               ) -> np.ndarray:
    """Moves [B, U] where UAVs that see the same tokens choose in turn: the UAV of tie rank r
    is asked again with the teammates of rank < r seen at the cells their moves lead to, so a
    pack that starts at one depot splits (sequential decoding; the network still picks every
    move). The first of each pack, and every UAV without a twin, keep `moves`. `asked` gets,
    per rank, (its rows [B*U] bool, the tokens, logits and values they were asked with)."""
    rank = tie_rank(state)
    top = int(rank.max())
    for r in range(1, top + 1):
        mates = np.where(rank < r, inst.tables.move_next[state.pos, moves], state.pos)
        tok = observe_tokens(inst, state, candidates, mates)
        with torch.no_grad():
            logits, value = net.run(tok)
        again = choose(logits, rng).reshape(moves.shape)
        moves = np.where(rank == r, again, moves)
        if asked is not None:
            asked.append(((rank == r).reshape(-1), tok, logits, value))
    return moves


def as_asked(tok: Tokens, logp: np.ndarray, value: np.ndarray, moves: np.ndarray,
             asked: list[tuple[np.ndarray, Tokens, torch.Tensor, torch.Tensor]]
             ) -> tuple[Tokens, np.ndarray, np.ndarray]:
    """The tokens, log-probabilities of `moves` [N] and values of one instance's rows, each
    row's from the forward that chose its move (`break_ties`' `asked`), so PPO's ratio and
    critic see what the decision saw."""
    for rows, again, logits, val in asked:
        lp = torch.log_softmax(logits, 1).gather(1, torch.as_tensor(moves)[:, None])[:, 0]
        logp = np.where(rows, lp.numpy(), logp)
        value = np.where(rows, val.numpy(), value)
        tok = Tokens(*(np.where(rows.reshape(-1, *[1] * (a.ndim - 1)), b, a)
                       for a, b in ((getattr(tok, f.name), getattr(again, f.name))
                                    for f in fields(Tokens))))
    return tok, logp, value


def play(insts: Sequence[Instance], states: Sequence[SimState], net: DeviceAttention,
         rng: np.random.Generator | None, buffers: list[TokenRollout] | None = None,
         reward_scale: float = 1.0, deadline: float | None = None,
         stats: dict[str, Any] | None = None, abort: bool = False,
         candidates: int | None = None, sequential: bool = False
         ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
    """Play every instance from its state to its horizon, all in one forward per slot; return
    each one's plan (moves, schedule [B, T, U]) and weighted AoI [B] as simulated (the score
    of the plan on the instance played, from its initial state). With `buffers`, record what
    PPO needs. Once the slots left could not all be hovered by `deadline` (a
    `time.perf_counter()` reading; a hovered slot costs what the schedule and simulator part of
    a slot does: twice the least it took in the slots after the first, counted once two were
    timed, so neither the first slot's one-off costs nor one slow slot cut the play) the
    network is no longer asked: every UAV hovers for the remaining slots (still scheduled by
    the rule), so a plan, hover tail included, comes back by the deadline;
    `stats["stopped_at"]` is then the first slot the network did not decide (None when it
    decided all). With `abort`, a play whose next slot would end past its
    deadline (it takes about as long as the last one) returns None at once instead (a search
    round that no longer fits is worth nothing; it has no tail).
    `candidates`: each UAV reads its K nearest devices (`features.observe_tokens`; None: all).
    `sequential`: twin UAVs choose in turn (`break_ties`); with `buffers` each row is recorded
    as the forward that chose its move saw it (`as_asked`)."""
    stopped_at = None
    states = list(states)
    plans = [(np.zeros((s.batch, i.horizon, i.n_uav), np.int64),
              np.zeros((s.batch, i.horizon, i.n_uav), np.int64), np.zeros(s.batch))
             for i, s in zip(insts, states, strict=True)]
    horizon = max(i.horizon for i in insts)
    hover_s = math.inf  # the least a slot's schedule and simulator steps took: a hover's cost
    timed = 0  # slots after the first whose schedule and simulator steps were timed
    slot_s = 0.0  # how long the last slot took: with `abort`, the next one is about as long
    for t in range(horizon):
        slot_begin = time.perf_counter()
        live = [k for k, i in enumerate(insts) if t < i.horizon]
        if abort:
            tail = slot_s
        else:
            tail = 2.0 * hover_s * (horizon - t) if timed >= 2 else 0.0
        late = stopped_at is not None or (deadline is not None and buffers is None
                                          and time.perf_counter() + tail > deadline)
        if late and abort:
            return None
        if late and stopped_at is None:
            stopped_at = t
        toks = [observe_tokens(insts[k], states[k], candidates) for k in live] if not late else [
            _Rows(states[k].batch * insts[k].n_uav) for k in live]
        if late:  # never with buffers: a hovered slot asks torch nothing
            moves = np.zeros(sum(tok.rows for tok in toks), dtype=np.int64)  # hover
        else:
            with torch.no_grad():
                logits, value = net.run(stack(toks))
            moves = choose(logits, rng)
            if buffers is not None:
                logp = torch.log_softmax(logits, 1).gather(
                    1, torch.as_tensor(moves)[:, None])[:, 0]
        start = 0
        sim_s = 0.0
        for k, tok in zip(live, toks, strict=True):
            inst, state = insts[k], states[k]
            rows = slice(start, start + tok.rows)
            start += tok.rows
            m = moves[rows].reshape(state.batch, inst.n_uav)
            asked: list[tuple[np.ndarray, Tokens, torch.Tensor, torch.Tensor]] = []
            if sequential and not late:
                m = break_ties(inst, state, m, net, rng, candidates, asked)
            begin = time.perf_counter()
            w = schedule_by_index(inst, state, weighted_age(inst, state))
            nxt, info = step(inst, state, m, w)
            sim_s += time.perf_counter() - begin
            plans[k][0][:, t], plans[k][1][:, t] = m, w
            plans[k][2][:] += info.weighted_age / inst.horizon
            if buffers is not None:
                buf, flat = buffers[k], m.reshape(-1)
                tok_k, lp_k, val_k = as_asked(tok, logp[rows].numpy(), value[rows].numpy(), flat,
                                              asked)
                buf.tokens.append(tok_k)
                buf.action.append(flat)
                buf.logp.append(lp_k)
                buf.value.append(val_k)
                wsum = float(inst.tables.weights.sum()) or 1.0
                buf.reward.append(-info.weighted_age / wsum / inst.aoi_max * reward_scale)
            states[k] = nxt
        if t > 0 and not late:
            hover_s, timed = min(hover_s, sim_s), timed + 1
        slot_s = time.perf_counter() - slot_begin
    if stats is not None:
        stats["stopped_at"] = stopped_at
    return plans


def greedy_scores(insts: Sequence[Instance], net: DeviceAttention, candidates: int | None = None,
                  sequential: bool = False) -> list[float]:
    """Re-simulated weighted AoI of the greedy plan on each instance (one batched play)."""
    from aoibench.problem import evaluate, make_plan

    plans = play(insts, [initial_state(i, 1) for i in insts], net, None, candidates=candidates,
                 sequential=sequential)
    return [float(evaluate(i, make_plan(i, "ppo-general", m[0], w[0])).weighted_aoi)
            for i, (m, w, _) in zip(insts, plans, strict=True)]
