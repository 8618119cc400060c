"""`Solver.warm_up` of the timing contract: every solver warms up without an instance, the torch
solvers leave torch at one thread (no OpenMP pool before the harness forks a cell), and a cell
forked after the warm-ups (torch, OR-Tools, Pyomo/HiGHS) solves, torch with more threads,
without hanging."""

from __future__ import annotations

import subprocess
import sys

import pytest

from aoibench.solvers.registry import make_solver, solver_names
from tests.conftest import ROOT


@pytest.mark.parametrize("name", solver_names())
def test_every_solver_warms_up_without_an_instance_and_twice(name: str) -> None:
    import torch

    threads = torch.get_num_threads()
    try:
        solver = make_solver(name)
        assert solver.warm_up() is None
        solver.warm_up()  # a second worker's warm-up in one process: nothing breaks
        if name in ("dqn", "dqn-demo", "ppo", "ppo-general"):
            assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)


# The server's part of the contract, in a fresh process: warm up, fork, solve in the child (the
# torch learners at two threads, their own setting) and exit; a thread pool started before the
# fork (torch's OpenMP, CP-SAT's workers, HiGHS's) would hang the child.
FORKED = r"""
import os, sys, tempfile
os.environ["AOIBENCH_CACHE"] = tempfile.mkdtemp()
import torch
from aoibench.problem import parse_instance
from aoibench.solvers.registry import make_solver

solvers = [make_solver("dqn", total_steps=96, num_envs=8, learning_starts=32, hidden=[8],
                       threads=2),
           make_solver("ppo", total_steps=96, num_envs=8, hidden=[8], threads=2),
           make_solver("ppo-general", search="greedy"),
           *(make_solver(name) for name in ("cpsat", "milp", "lns", "tour"))]
for s in solvers:
    s.warm_up()
assert torch.get_num_threads() == 1
inst = parse_instance({"name": "forked", "grid": {"size": 5}, "horizon": 12,
                       "uav": {"count": 2}, "devices": {"count": 3, "seed": 2}})
pid = os.fork()
if pid == 0:
    torch.set_num_threads(2)
    torch.ones(256, 256) @ torch.ones(256, 256)  # a parallel op in the child
    for s in solvers:
        s.solve(inst, seed=0, time_limit_s=2.0)
    os._exit(0)
_, status = os.waitpid(pid, 0)
sys.exit(os.waitstatus_to_exitcode(status))
"""


@pytest.mark.slow
def test_a_cell_forked_after_the_warm_ups_solves_with_more_threads() -> None:
    proc = subprocess.run([sys.executable, "-c", FORKED], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, env={"PYTHONPATH": str(ROOT),
                                                       "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
