"""The solver interface: a solver gets an instance, a seed and a time budget, and returns a plan.

Like benchopt, a solver is one small class in one file with a kebab-case `name`; it never scores
its own plan (the harness re-simulates every plan with `aoibench.problem.evaluate`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from aoibench.problem import Instance, Plan

if TYPE_CHECKING:
    from aoibench.problem.anytime import AnytimePoint

# Statuses. `optimal` only when proven; an exact solver stopped at its limit with an
# incumbent says `feasible` and reports its `gap`.
#: A cell whose solver returned a plan ends in one of these (`timeout`: the solver's own time
#: limit stopped it, and it returned a plan all the same, e.g. a placeholder).
PLAN_STATUSES = ("optimal", "feasible", "timeout")
#: The harness killed the cell at its deadline (time limit + grace): no plan.
OVERTIME = "overtime"
#: A cell the harness could not get a plan from: the solver raised (`error`), ran past the
#: harness's deadline (`overtime`), or its process died / ran out of memory (`killed`).
FAILED_STATUSES = ("error", OVERTIME, "killed")
#: Every status of a cell without a plan: the failures and `n/a` (the solver does not apply).
NO_PLAN_STATUSES = (*FAILED_STATUSES, "n/a")
#: Each status means one thing: a plan status always has a plan, the others never.
STATUSES = (*PLAN_STATUSES, *NO_PLAN_STATUSES)

#: How reports group solvers: "classical" (planners and exact methods), "baseline" (the random
#: walks), "drl" (pure reinforcement learning) and "hybrid" (learning with a planner in the
#: loop, reported apart). There is no default: the headline section compares "drl" with
#: "classical", so a DRL plugin that forgot to say what it is must not pass as a planner.
FAMILIES = ("classical", "baseline", "drl", "hybrid")
#: The group of a solver whose `family` is not one of FAMILIES (left unset, or misspelt).
UNSET_FAMILY = "unset"


def check_option_types(solver: str, options: dict[str, Any],
                       types: dict[str, type | tuple[type, ...]]) -> None:
    """InputError (field `--option SOLVER.KEY`) for a key outside `types` or a value of another
    type; an int is accepted where a float is expected, a bool never where a number is."""
    from aoibench.problem.errors import InputError

    for key, value in options.items():
        where = f"--option {solver}.{key}"
        if key not in types:
            known = ", ".join(sorted(types)) or "none"
            raise InputError(f"unknown option {key!r} of solver {solver!r}; known: {known}",
                             field=where)
        want = types[key] if isinstance(types[key], tuple) else (types[key],)
        if float in want and isinstance(value, int) and not isinstance(value, bool):
            continue
        if isinstance(value, bool) and bool not in want:
            ok = False
        else:
            ok = isinstance(value, want)
        if not ok:
            names = " or ".join(t.__name__ for t in want)
            raise InputError(f"expected {names}, got {value!r}", field=where)


def family_of_solver(cls: type[Solver]) -> str:
    """The report group of a solver class: its `family` when it is one of FAMILIES, else
    UNSET_FAMILY."""
    fam = getattr(cls, "family", UNSET_FAMILY)
    return fam if fam in FAMILIES else UNSET_FAMILY


#: Seconds a solver's `warm_up` may take (per worker); past it the solver's cells are `error`.
WARM_UP_LIMIT_S = 60.0


class NotApplicable(Exception):
    """Raised by a solver that does not apply to an instance (the harness records `n/a`)."""


def memory_refusal(solver: Solver, inst: Instance, limit_mb: float) -> str | None:
    """Why `solver` must not run on `inst` under an address-space limit of `limit_mb` MB (its
    `memory_mb` estimate is over it), or None (it fits, it gives no estimate, or no limit: 0).
    Asked before the solve, so that an instance too large is refused with its size, never
    killed for memory halfway."""
    if not limit_mb or limit_mb <= 0:
        return None
    need = solver.memory_mb(inst)
    if need is None or need <= limit_mb:
        return None
    return (f"{solver.name} needs ~{need / 1024:.1f} GB on {inst.name} (grid {inst.n}x{inst.n}, "
            f"{inst.n_uav} UAVs, {inst.n_devices} devices, T={inst.horizon}), over the "
            f"{limit_mb / 1024:g} GB cell memory limit")


@dataclass(frozen=True)
class SolveResult:
    """A solver's answer: the plan, its status and metadata (bound, gap, objective, ...)."""

    plan: Plan
    status: str = "feasible"
    meta: dict[str, Any] = field(default_factory=dict)
    #: Quality against time of an improving solver: `AnytimePoint`s, the plan it held some
    #: seconds into its solve and the score it believes that plan has
    #: (`aoibench.problem.anytime.AnytimeTrace.record_plan` records them). The harness
    #: re-simulates every point (a wrong score makes the cell an `error`) and stores its own
    #: scores as the cell's `anytime` list, ending with the final plan. Bare
    #: `(wall_s, weighted_aoi)` pairs cannot be checked: the harness drops them with a warning.
    anytime: tuple[AnytimePoint | tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        if self.status not in PLAN_STATUSES:
            raise ValueError(f"a returned plan has status optimal, feasible or timeout, not "
                             f"{self.status!r}")


class Solver:
    """Base class of every solver. Subclasses set `name`, `summary` and implement `solve`.

    Options are keyword arguments of the constructor (e.g. `Dqn(steps=20000)`); `config()`
    returns them so that the harness can key cached results on the solver's configuration.
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    #: True when the same seed always gives the same plan on the same machine.
    deterministic: ClassVar[bool] = True
    #: True for solvers whose result depends on the seed (the harness runs several seeds).
    uses_seed: ClassVar[bool] = False
    #: How reports group it: one of FAMILIES. Every solver sets it; one that does not is
    #: listed and reported as "unset", never as classical (see `family_of_solver`).
    family: ClassVar[str] = UNSET_FAMILY

    #: The options this solver takes and their types (`{"max_vars": int}`), checked by
    #: `check_options`; None accepts any keyword (a plugin that declares nothing).
    option_types: ClassVar[dict[str, type | tuple[type, ...]] | None] = None
    #: Distributions this solver computes with that its modules do not import themselves
    #: (`("highspy",)` for HiGHS behind Pyomo): their versions enter its cells' keys, beside
    #: those of every library its modules import (`aoibench.fingerprint`).
    libraries: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def input_files(cls, options: dict[str, Any]) -> list[Path]:
        """Files this solver reads with these options (a shipped or given checkpoint, a data
        table): their bytes enter the cell key and the checkpoint key (`aoibench.fingerprint`),
        so a replaced file reruns its cells. Default: none. A solver shipping a pre-trained
        model returns its path here, e.g. `[Path(__file__).with_name("model.pt")]`."""
        return []

    @classmethod
    def uses_solvers(cls, options: dict[str, Any]) -> list[str]:
        """Ids of the solvers whose plans this one starts from with these options (a warm
        start, LNS's start plans): it runs them by name through the registry, which no static
        import shows, so their fingerprints enter this one's. Default: none."""
        return []

    def __init__(self, **options: Any) -> None:
        type(self).check_options(options)
        self.options = dict(options)

    @classmethod
    def check_options(cls, options: dict[str, Any]) -> None:
        """Raise InputError naming `SOLVER.KEY` for an unknown or ill-typed option. This is the
        one validation path of every solver: the harness builds each solver with its options
        before any cell runs. Subclasses with richer options override it."""
        if cls.option_types is not None:
            check_option_types(cls.name, options, cls.option_types)

    def config(self) -> dict[str, Any]:
        return dict(self.options)

    def applicable(self, inst: Instance) -> str | None:
        """Why this solver does not apply to `inst`, or None when it does."""
        return None

    def memory_mb(self, inst: Instance) -> float | None:
        """Estimated peak address space in MB of a solve of `inst`, computed from the sizes in
        milliseconds (nothing is built), or None when the solver gives no estimate. The
        harness refuses a cell whose estimate is over its memory limit (`memory_refusal`):
        `n/a` in a run, exit 2 from `aoibench solve`."""
        return None

    def warm_up(self) -> None:
        """Instance-independent preparation, run once per worker process before any clock
        starts (the timing contract, docs/harness.md): import heavy libraries (torch, OR-Tools,
        Pyomo), load a shipped checkpoint, take a first optimizer step or compile. It never
        sees an instance; what it loads stays in module-level state that the forked cells
        inherit. Its time is measured and reported per solver, never charged to a cell (at
        most `WARM_UP_LIMIT_S`; past that, or when it raises, the solver's cells are `error`).
        It must start no thread pool (torch: `torch.set_num_threads(1)` before any op): a
        forked cell inherits no threads, and an OpenMP pool started before the fork hangs the
        child. Default: nothing."""

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        """The plan for `inst`. The clock of the timing contract runs from this call to its
        return: a solver stops within `time_limit_s` of the call (everything that sees the
        instance counts; `warm_up` does not)."""
        raise NotImplementedError
