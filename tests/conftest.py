from __future__ import annotations

import sys
from pathlib import Path

import pytest
import yaml

from aoibench.problem import Instance, load_instance

ROOT = Path(__file__).resolve().parents[1]


def slow_except(values, *fast):
    """Parametrize `values` with only those in `fast` in the fast tier (`make test`), the rest
    marked slow (`make test-slow`): one case of a capability is enough for the fast tier, CI
    runs every case in the slow tier. A tuple value is one case of several arguments."""
    missing = [f for f in fast if f not in values]
    assert not missing, f"not among the cases: {missing}"
    return [pytest.param(*(v if isinstance(v, tuple) else (v,)),
                         marks=() if v in fast else pytest.mark.slow) for v in values]


def write_instance(tmp_path: Path, data: dict, name: str = "inst") -> Path:
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump({"name": name, **data}, sort_keys=False))
    return p


@pytest.fixture
def make_instance(tmp_path: Path):
    def _make(**data) -> Instance:
        name = data.pop("name", "inst")
        return load_instance(write_instance(tmp_path, data, name))

    return _make


@pytest.fixture
def aoibench_cmd() -> list[str]:
    return [sys.executable, "-m", "aoibench"]


def pytest_configure(config) -> None:
    # DQN checkpoints of the tests go to a fresh folder, never to the user's cache.
    import os
    import tempfile

    os.environ["AOIBENCH_CACHE"] = tempfile.mkdtemp(prefix="aoibench-test-cache-")
    # Runs in the tests compute their bounds with a small budget: any budget gives a valid
    # bound (weak duality), and the checks against it are the same; tests of the bound itself
    # give their own budgets.
    os.environ.setdefault("AOIBENCH_BOUND", "2,100")
