"""Code fingerprints cover what a result depends on: the solver's static import closure (function
level imports included), the library versions, its input files."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from aoibench.fingerprint import code_fingerprint, fingerprint_parts, import_closure
from aoibench.solvers.registry import get_solver
from tests.conftest import ROOT

# In a temporary copy of the package: the dqn cell key, its checkpoint's cache path, and
# whether a checkpoint written under the first fingerprint loads under the current one.
PROBE = r"""
import json, sys
from pathlib import Path
import aoibench
assert Path(aoibench.__file__).resolve().is_relative_to(Path(sys.argv[1]).resolve())
from aoibench.harness.cells import load_sources, plan_cells
from aoibench.drl.checkpoint import cache_path, identity_hash
from aoibench.solvers.drl_base import solver_code
from aoibench.drl.dqn import DqnConfig
from aoibench.solvers.registry import make_solver
insts = load_sources([Path(sys.argv[2])])
cell, greedy = plan_cells(insts, ["dqn", "greedy-max-age"], seeds=1, time_limit_s=5.0)
inst = insts[0][0]
solver = make_solver("dqn")
cfg = DqnConfig.from_options({}).resolve(inst)
code = solver_code(solver)
print(json.dumps({"key": cell.key, "code": code, "greedy": greedy.key,
                  "path": str(cache_path("", inst, identity_hash(cfg.identity()), 0, code,
                                         budget_s=5.0))}))
"""


def _probe(pkg_root: Path, inst: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", PROBE, str(pkg_root), str(inst)],
                          capture_output=True, text=True, timeout=120, cwd=pkg_root,
                          env={"PYTHONPATH": str(pkg_root), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_dqn_closure_holds_the_learner_modules_it_imports_inside_solve() -> None:
    mods = fingerprint_parts(get_solver("dqn"))["modules"]
    for m in ("aoibench.drl.dqn", "aoibench.drl.features", "aoibench.drl.env",
              "aoibench.drl.checkpoint", "aoibench.solvers.base", "aoibench.problem.simulator"):
        assert m in mods, m
    assert "aoibench.solvers.lns" not in mods and "aoibench.harness.runner" not in mods
    assert "aoibench.solvers.timeexpanded" in fingerprint_parts(get_solver("lns"))["modules"]
    libs = fingerprint_parts(get_solver("dqn"))["libraries"]
    assert "torch" in libs and "ortools" not in libs
    assert "highspy" in fingerprint_parts(get_solver("milp"))["libraries"]


@pytest.mark.slow  # a fresh interpreter; the fast tier: an edited module (below)
def test_fingerprint_imports_nothing() -> None:
    code = ("import sys; from aoibench.fingerprint import code_fingerprint;"
            "from aoibench.solvers.registry import get_solver;"
            "[code_fingerprint(get_solver(n)) for n in ('dqn', 'ppo', 'milp', 'cpsat')];"
            "print(sorted(m for m in ('torch', 'ortools', 'pyomo', 'highspy')"
            " if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.slow  # two runs; the fast tier: the keys in process (the tests below)
def test_editing_a_drl_module_changes_the_dqn_key_and_refuses_the_old_checkpoint(
        tmp_path: Path) -> None:
    pkg = tmp_path / "copy"
    shutil.copytree(ROOT / "aoibench", pkg / "aoibench",
                    ignore=shutil.ignore_patterns("__pycache__"))
    inst = ROOT / "instances" / "tiny" / sorted(p.name for p in
                                                (ROOT / "instances" / "tiny").glob("*.yaml"))[0]
    before = _probe(pkg, inst)
    assert _probe(pkg, inst) == before  # stable
    # an edit to a module the DQN imports only inside solve(), through drl/dqn.py
    with open(pkg / "aoibench" / "drl" / "features.py", "a", encoding="utf-8") as f:
        f.write("\n# an edit\n")
    after = _probe(pkg, inst)
    assert after["key"] != before["key"]
    assert after["code"] != before["code"]
    assert after["path"] != before["path"]  # the old checkpoint is never looked up ...
    assert after["greedy"] == before["greedy"]  # a solver that does not import it is kept

    # ... and a checkpoint trained by the old code is refused by name
    pytest.importorskip("torch")
    from aoibench.drl.checkpoint import load_model_checkpoint, save_model_checkpoint
    from aoibench.problem import InputError, load_instance

    inst_obj = load_instance(inst)
    ck = save_model_checkpoint(tmp_path / "old.pt", inst_obj, fmt="aoibench-dqn/1",
                               state_dict={}, identity={}, seed=0, stats={},
                               code=before["code"])
    assert load_model_checkpoint(ck, fmt="aoibench-dqn/1", code=before["code"])["code"] \
        == before["code"]
    with pytest.raises(InputError, match="other code"):
        load_model_checkpoint(ck, fmt="aoibench-dqn/1", inst=inst_obj, code=after["code"])


def test_an_unrelated_module_leaves_the_key_alone(tmp_path: Path) -> None:
    closure = import_closure(["aoibench.solvers.greedy"])
    assert "aoibench.drl.features" not in closure.modules
    assert "aoibench.harness.store" not in closure.modules


def test_input_files_enter_the_key(tmp_path: Path) -> None:
    from aoibench.solvers.base import Solver

    model = tmp_path / "model.pt"
    model.write_bytes(b"weights v1")

    class Shipped(Solver):
        name = "shipped"
        summary = "a solver with a shipped model"

        @classmethod
        def input_files(cls, options):
            return [model]

    first = code_fingerprint(Shipped)
    model.write_bytes(b"weights v2")
    assert code_fingerprint(Shipped) != first
    dqn = get_solver("dqn")
    model.write_bytes(b"weights v1")
    assert code_fingerprint(dqn, {"checkpoint": str(model)}) != code_fingerprint(dqn)


def test_solvers_run_by_name_count_as_code() -> None:
    lns = fingerprint_parts(get_solver("lns"))["modules"]
    assert "aoibench.solvers.greedy" in lns and "aoibench.solvers.tour" in lns
    only = fingerprint_parts(get_solver("lns"), {"starts": "greedy-max-age"})["modules"]
    assert "aoibench.solvers.tour" not in only
    cpsat = get_solver("cpsat")
    assert "aoibench.solvers.greedy" in fingerprint_parts(cpsat)["modules"]
    assert "aoibench.solvers.greedy" not in fingerprint_parts(cpsat, {"warm_start": None}
                                                              )["modules"]


# In a temporary copy of the package: the code keys of the DRL solvers.
KEYS = r"""
import json, sys
from pathlib import Path
import aoibench
assert Path(aoibench.__file__).resolve().is_relative_to(Path(sys.argv[1]).resolve())
from aoibench.fingerprint import code_fingerprint
from aoibench.solvers.registry import get_solver
print(json.dumps({n: code_fingerprint(get_solver(n)) for n in ("dqn", "ppo", "ppo-general")}))
"""


def test_editing_the_dqn_leaves_the_ppo_keys_alone(tmp_path: Path) -> None:
    pkg = tmp_path / "copy"
    shutil.copytree(ROOT / "aoibench", pkg / "aoibench",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pt"))
    shutil.copy(ROOT / "aoibench" / "models" / "ppo-general.pt",
                pkg / "aoibench" / "models" / "ppo-general.pt")

    def keys() -> dict[str, str]:
        proc = subprocess.run([sys.executable, "-c", KEYS, str(pkg)], capture_output=True,
                              text=True, timeout=120, cwd=pkg,
                              env={"PYTHONPATH": str(pkg), "PATH": "/usr/bin:/bin"})
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout)

    before = keys()
    with open(pkg / "aoibench" / "drl" / "dqn.py", "a", encoding="utf-8") as f:
        f.write("\n# an edit\n")
    after = keys()
    assert after["dqn"] != before["dqn"]  # the probe sees the edit ...
    assert after["ppo"] == before["ppo"]  # ... which no PPO runs
    assert after["ppo-general"] == before["ppo-general"]


UPPER = ("aoibench.solvers", "aoibench.harness", "aoibench.fingerprint")


def test_no_drl_module_imports_above_drl() -> None:
    """Every module of aoibench/drl/, its function-level imports included, and everything they
    import in turn: none of solvers/, harness/ or the fingerprint (the arrow points down)."""
    from aoibench.fingerprint import _imports

    drl = ROOT / "aoibench" / "drl"
    names = [f"aoibench.drl.{p.stem}" if p.stem != "__init__" else "aoibench.drl"
             for p in sorted(drl.glob("*.py"))]
    assert "aoibench.drl.ppo_general" in names and "aoibench.drl.checkpoint" in names
    for name in names:  # direct imports, named per file
        path = drl / (name.rpartition(".")[2] + ".py" if name != "aoibench.drl"
                      else "__init__.py")
        bad = sorted(m for m in _imports(path, name) if m.startswith(UPPER))
        assert not bad, f"{name} imports {bad}"
    reached = import_closure(names).modules  # and transitively, through problem/ and the rest
    assert not sorted(m for m in reached if m.startswith(UPPER))
    assert "aoibench.drl.dqn" not in import_closure(["aoibench.drl.checkpoint"]).modules
