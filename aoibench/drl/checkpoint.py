"""DRL checkpoints, generic: any algorithm's `save_model_checkpoint` / `load_model_checkpoint`
(weights, the resolved config's identity, the instance hash, library versions) and the solvers'
cache paths. An algorithm's own loading (its config type) lives in its module
(`aoibench.drl.dqn.load_checkpoint`), so this module imports no learner.

A checkpoint is one `torch.save` file of plain data (a dict of tensors, str, numbers, lists),
read back with `weights_only=True`. It is bound to one instance (by `Instance.hash`) and one
config identity: loading it for another instance or config raises `InputError` saying what
differs, never a silent mismatch. A cached checkpoint is also bound to the code that trained it
(the solver's code fingerprint, computed in `aoibench.solvers.drl_base.solver_code` and handed
down): the fingerprint is part of its file name and of the file, and one trained by other code
is refused.
"""

from __future__ import annotations

import glob
import hashlib
import json
import math
import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

from aoibench.fileio import atomic_write_with
from aoibench.problem import InputError, Instance

CACHE_ENV = "AOIBENCH_CACHE"
C = TypeVar("C")


def library_versions() -> dict[str, str]:
    """Versions of what produced the weights (for the record; not checked on load)."""
    import numpy
    import torch

    import aoibench

    out = {"aoibench": aoibench.__version__, "torch": str(torch.__version__),
           "numpy": numpy.__version__, "python": platform.python_version()}
    try:
        import gymnasium

        out["gymnasium"] = str(gymnasium.__version__)
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        pass
    return out


def cache_dir() -> Path:
    """Where the DRL solvers cache checkpoints: $AOIBENCH_CACHE, else ~/.cache/aoibench/dqn
    (the name predates the other learners; changing it would orphan every cached model)."""
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else Path.home() / ".cache" / "aoibench" / "dqn"


def budget_tag(budget_s: float) -> str:
    """A budget as it appears in a cache file name: seconds to the microsecond, without an
    exponent or trailing zeros ("3", "20", "2.5"), so that equal budgets give equal names."""
    return f"{float(budget_s):.6f}".rstrip("0").rstrip(".") or "0"


def cache_path(tag: str, inst: Instance, config_id: str, seed: int, code: str, *,
               budget_s: float) -> Path:
    """The cache file of a DRL solver's checkpoint:
    `<tag><instance>-<hash>-<config>-<code>-s<seed>-b<budget>.pt` in `cache_dir()`, built by
    `aoibench.safepath.safe_join` (instance names are user data). `code` is the solver's
    `code_fingerprint`: a checkpoint trained by other code (an edited drl/ module, another torch)
    is never found, so it is trained again. `budget_s` is the budget it was trained for
    (`budget_tag`): a time-limited run is that budget's result only, so checkpoints of a 3 s
    and a 20 s cell of the same instance, config and seed are two files."""
    from aoibench.safepath import safe_join

    return safe_join(cache_dir(), f"{_cache_stem(tag, inst, config_id, seed, code)}"
                                  f"{budget_tag(budget_s)}.pt")


def _cache_stem(tag: str, inst: Instance, config_id: str, seed: int, code: str) -> str:
    return f"{tag}{inst.name}-{inst.hash}-{config_id}-{code}-s{int(seed)}-b"


def cached_budgets(tag: str, inst: Instance, config_id: str, seed: int, code: str
                   ) -> list[tuple[float, Path]]:
    """(budget in the name, path) of every cache file of this solver, instance, config, code
    and seed, whatever its budget, by budget: where a solve looks for a checkpoint of another
    budget that serves it (`aoibench.solvers.drl_base`). A name whose budget does not parse is
    left out."""
    stem = _cache_stem(tag, inst, config_id, seed, code)
    out = []
    for path in cache_dir().glob(glob.escape(stem) + "*.pt"):
        try:
            budget = float(path.name[len(stem):-len(".pt")])
        except ValueError:
            continue
        if math.isfinite(budget):
            out.append((budget, path))
    return sorted(out)


# ---------------------------------------------------------------------------------------------
# Generic model checkpoints (any algorithm: a format tag, weights, a config identity)


def save_model_checkpoint(path: str | Path, inst: Instance, *, fmt: str,
                          state_dict: dict[str, Any], identity: dict[str, Any], seed: int,
                          stats: dict[str, Any], code: str = "") -> Path:
    """Write a checkpoint of format `fmt` (e.g. "aoibench-ppo/1") atomically: plain data only,
    so that `load_model_checkpoint` reads it with `weights_only=True`. `code` is the training
    solver's code fingerprint (checked by a load that asks for one)."""
    import torch

    p = Path(path)
    blob = {
        "format": fmt, "state_dict": state_dict,
        "config": json.loads(json.dumps(identity)),
        "instance_hash": inst.hash, "instance_name": inst.name, "seed": int(seed),
        "stats": json.loads(json.dumps(stats, default=str)), "versions": library_versions(),
        "code": str(code),
    }
    atomic_write_with(p, lambda tmp: torch.save(blob, tmp))
    return p


def read_checkpoint_file(path: str | Path, *, fmt: str, kind: str = "") -> dict[str, Any]:
    """The plain-data dict of a checkpoint of format `fmt` (`torch.load(weights_only=True)`);
    `InputError` naming the file when it is missing, unreadable or of another format."""
    import torch

    src = str(path)
    try:
        blob = torch.load(src, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise InputError("checkpoint not found", source=src) from None
    except Exception as exc:  # noqa: BLE001 - any unreadable file is bad input
        raise InputError(f"not a readable {kind}checkpoint ({type(exc).__name__})",
                         source=src) from None
    if not isinstance(blob, dict) or blob.get("format") != fmt:
        raise InputError(f"not an {fmt} checkpoint", source=src)
    return blob


def load_model_checkpoint(path: str | Path, *, fmt: str, inst: Instance | None = None,
                          identity: dict[str, Any] | None = None, kind: str = "",
                          code: str | None = None) -> dict[str, Any]:
    """Read a checkpoint of format `fmt` (`weights_only=True`); with `inst` / `identity` /
    `code` given, refuse one made for another instance, another config or by other code (another
    code fingerprint) with an `InputError` naming the difference. Returns the stored dict
    (state_dict, config, instance_hash, seed, stats, code, ...)."""
    src = str(path)
    blob = read_checkpoint_file(path, fmt=fmt, kind=kind)
    if inst is not None and blob.get("instance_hash") != inst.hash:
        raise InputError(
            f"checkpoint was trained on instance {blob.get('instance_name')!r} "
            f"(hash {blob.get('instance_hash')}), not on {inst.name!r} (hash {inst.hash}); "
            "train one for this instance", source=src,
        )
    if identity is not None:
        want = json.loads(json.dumps(identity))
        have = blob.get("config", {})
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        if diff:
            shown = ", ".join(f"{k}: checkpoint {have.get(k)!r} vs asked {want.get(k)!r}"
                              for k in diff)
            raise InputError(f"checkpoint was trained with another {kind}config ({shown})",
                             source=src)
    if code is not None and blob.get("code") != code:
        raise InputError(f"checkpoint was trained by other code (code fingerprint "
                         f"{blob.get('code')!r}, this solver's is {code!r}): an edited module "
                         "or another library version; train it again", source=src)
    return blob


@dataclass(frozen=True)
class ModelCheckpoint(Generic[C]):
    """A loaded per-instance checkpoint, its config rebuilt by the algorithm that reads it."""

    state_dict: dict[str, Any]
    """The weights."""
    config: C
    """The resolved config they were trained with."""
    instance_hash: str
    """`Instance.hash` of the instance trained on."""
    instance_name: str
    """Its name."""
    seed: int
    """The training seed."""
    stats: dict[str, Any]
    """What the training run did (`TrainResult.stats`)."""
    versions: dict[str, str]
    """Library versions that produced it."""

    @staticmethod
    def of(blob: dict[str, Any], config: C) -> ModelCheckpoint[C]:
        """From `load_model_checkpoint`'s dict and the config its identity gives."""
        return ModelCheckpoint(
            state_dict=blob["state_dict"], config=config, instance_hash=blob["instance_hash"],
            instance_name=blob["instance_name"], seed=int(blob.get("seed", 0)),
            stats=dict(blob.get("stats", {})), versions=dict(blob.get("versions", {})))


def identity_hash(identity: dict[str, Any]) -> str:
    """Short stable hash of a config identity (for cache file names)."""
    blob = json.dumps(identity, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:12]
