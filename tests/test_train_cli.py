"""`aoibench train` refuses a budget that is not positive and an unknown device: exit 2 naming
the option, nothing written (no checkpoint, no learning curve)."""

from __future__ import annotations

import subprocess

import pytest

from tests.conftest import slow_except, write_instance

BAD = [
    (["--steps", "-5"], "--steps"),
    (["--steps", "0"], "--steps"),
    (["--time-limit", "0"], "--time-limit"),
    (["--time-limit", "-2.5"], "--time-limit"),
    (["--device", "tpu"], "--device"),
    (["--device", "cuda:first"], "--device"),
]


# The fast tier: a bad device (train's own option); every case in the slow tier.
@pytest.mark.parametrize(("args", "option"), slow_except(BAD, BAD[4]))
def test_bad_input_exits_2_and_writes_nothing(tmp_path, aoibench_cmd, args, option) -> None:
    inst = write_instance(tmp_path, {"horizon": 10, "grid": {"size": 5}}, "t")
    before = sorted(tmp_path.rglob("*"))
    proc = subprocess.run([*aoibench_cmd, "train", str(inst), "--out", str(tmp_path / "t.pt"),
                           *args], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert option in proc.stderr
    assert sorted(tmp_path.rglob("*")) == before
