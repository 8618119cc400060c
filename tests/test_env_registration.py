"""`import aoibench.drl` registers the Gymnasium id without torch; the module-qualified id works
from a bare interpreter; the README's "Use the environments" lines run as written (SB3's PPO,
sb3-contrib's MaskablePPO on `action_masks()`, PettingZoo)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from tests.conftest import ROOT

# The README's "Use the environments" section, verbatim; the tests only shrink the step count.
README_PPO = """\
import gymnasium as gym
import aoibench.drl  # registers aoibench/UAVAoI-v0 (torch loads only with the learner)
from stable_baselines3 import PPO

env = gym.make("aoibench/UAVAoI-v0", instance="instances/paper/fig2-5dir-u1-d5.yaml")
model = PPO("MlpPolicy", env, seed=0, verbose=0)
model.learn(total_timesteps=50_000)

obs, info = env.reset(seed=0)
done, total = False, 0.0
while not done:
    action, _ = model.predict(obs, deterministic=True)
    obs, reward, terminated, truncated, info = env.step(action)
    total += reward
    done = terminated or truncated
print("episode return", total)
"""

README_MASKABLE_PPO = """\
import gymnasium as gym
import aoibench.drl  # registers aoibench/UAVAoI-v0
from sb3_contrib import MaskablePPO

env = gym.make("aoibench/UAVAoI-v0", instance="instances/paper/fig2-5dir-u2-d5.yaml")
model = MaskablePPO("MlpPolicy", env, seed=0, verbose=0)  # reads env.action_masks()
model.learn(total_timesteps=50_000)

obs, info = env.reset(seed=0)
done, total = False, 0.0
while not done:
    masks = env.unwrapped.action_masks()
    action, _ = model.predict(obs, action_masks=masks, deterministic=True)
    obs, reward, terminated, truncated, info = env.step(action)
    total += reward
    done = terminated or truncated
print("episode return", total)
"""

README_PETTINGZOO = """\
from aoibench.drl.pettingzoo_env import parallel_env

env = parallel_env("instances/paper/fig2-5dir-u2-d5.yaml")  # one agent per UAV
obs, infos = env.reset(seed=0)
while env.agents:
    actions = {a: env.action_space(a).sample(mask=infos[a]["action_mask"]) for a in env.agents}
    obs, rewards, terminations, truncations, infos = env.step(actions)
"""


def _python(code: str, timeout: int = 300) -> subprocess.CompletedProcess:
    """Run code in a fresh interpreter from the repository root (as a user of a checkout)."""
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def test_import_registers_the_env_without_torch() -> None:
    proc = _python(textwrap.dedent("""
        import sys
        import gymnasium as gym
        import aoibench.drl
        env = gym.make("aoibench/UAVAoI-v0")
        obs, info = env.reset(seed=0)
        env.step(env.action_space.sample(mask=info["action_mask"]))
        assert "torch" not in sys.modules, "importing the env loaded torch"
        print(gym.spec("aoibench/UAVAoI-v0").entry_point)
    """))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "aoibench.drl.env:UAVAoIEnv"


@pytest.mark.slow  # one process test per file (the import without torch, above)
def test_module_qualified_id_from_a_bare_interpreter() -> None:
    proc = _python(textwrap.dedent("""
        import sys
        import gymnasium as gym
        assert "aoibench" not in sys.modules
        env = gym.make("aoibench.drl.env:aoibench/UAVAoI-v0",
                       instance="instances/paper/fig2-5dir-u1-d5.yaml")
        obs, _ = env.reset(seed=0)
        print(env.unwrapped.inst.name, obs.shape[0])
    """))
    assert proc.returncode == 0, proc.stderr
    name, dim = proc.stdout.split()
    assert name == "fig2-5dir-u1-d5" and int(dim) == 5 * 1 + 5 + 1


def test_registration_twice_is_harmless() -> None:
    import gymnasium as gym

    import aoibench.drl
    import aoibench.drl.env

    aoibench.drl.register_envs()
    aoibench.drl.env.register()
    assert gym.spec(aoibench.drl.ENV_ID).entry_point == aoibench.drl.ENTRY_POINT


@pytest.mark.slow  # the fast tier: the MaskablePPO lines (below), the same env through SB3
def test_readme_ppo_lines_run() -> None:
    pytest.importorskip("stable_baselines3")
    assert "total_timesteps=50_000" in README_PPO
    code = README_PPO.replace("total_timesteps=50_000", "total_timesteps=64").replace(
        'seed=0, verbose=0', 'seed=0, verbose=0, n_steps=32, batch_size=32, n_epochs=1')
    proc = _python(code)
    assert proc.returncode == 0, proc.stderr
    ret = float(proc.stdout.split("episode return")[1])
    assert ret < 0  # the reward is minus the weighted age: never positive over an episode


def _maskable_code() -> str:
    code = README_MASKABLE_PPO.replace("total_timesteps=50_000", "total_timesteps=64").replace(
        'seed=0, verbose=0', 'seed=0, verbose=0, n_steps=32, batch_size=32, n_epochs=1')
    # The rollout must never take a masked action: a move off the grid is flown as a hover and
    # counted as `clipped`, so check the masks the loop used against the actions it took.
    code = code.replace("    obs, reward, terminated, truncated, info = env.step(action)\n",
                        "    assert masks.dtype == bool and masks.shape == (sum(env.action_space"
                        ".nvec),)\n    start = 0\n    for k, n in enumerate(env.action_space.nvec):"
                        "\n        assert masks[start + action[k]]\n        start += n\n"
                        "    obs, reward, terminated, truncated, info = env.step(action)\n")
    assert "assert masks[" in code
    return code


def test_readme_maskable_ppo_lines_run_in_process(monkeypatch, capsys) -> None:
    """The fast tier's SB3 check: the same lines, in this process (no fresh interpreter to
    import torch and SB3 again); the slow test below runs them as a user would."""
    pytest.importorskip("sb3_contrib")
    monkeypatch.chdir(ROOT)
    exec(compile(_maskable_code(), "README.md", "exec"), {"__name__": "__main__"})
    assert float(capsys.readouterr().out.split("episode return")[1]) < 0


@pytest.mark.slow  # the fast tier: the same lines in process (above)
def test_readme_maskable_ppo_lines_run() -> None:
    pytest.importorskip("sb3_contrib")
    proc = _python(_maskable_code())
    assert proc.returncode == 0, proc.stderr
    assert float(proc.stdout.split("episode return")[1]) < 0


def test_action_masks_is_the_flat_info_mask() -> None:
    import numpy as np

    from aoibench.drl.env import UAVAoIEnv

    env = UAVAoIEnv(ROOT / "instances/paper/fig2-5dir-u2-d5.yaml")
    _, info = env.reset(seed=0)
    flat = env.action_masks()
    assert flat.dtype == bool and flat.shape == (int(env.action_space.nvec.sum()),)
    assert np.array_equal(flat, np.concatenate(info["action_mask"]).astype(bool))
    assert not flat.all()  # a corner depot: some moves leave the grid


@pytest.mark.slow  # one process test per file; PettingZoo in process: tests/test_pettingzoo.py
def test_readme_pettingzoo_lines_run() -> None:
    proc = _python(README_PETTINGZOO + "print(len(env.possible_agents))\n", timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "2"


def test_the_snippets_tested_here_are_the_readme_ones() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert README_PPO in readme
    assert README_PETTINGZOO in readme
    assert README_MASKABLE_PPO in readme
