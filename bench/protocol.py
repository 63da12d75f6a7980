"""The evaluation protocol: which seeds and scenarios may inform a choice, and which only report.

The rule (this module is its one owner; everything else asks it):

* **Development split** ``"dev"``: seeds 0–9.  The only seeds any tuning, selection, harness
  (``paper/experiments/``) or decision-log experiment may use.  The ``quick``, ``standard`` and
  ``paper`` profiles run on them (seeds 0 … N−1), so their committed baselines keep holding.
* **Test split** ``"test"``: seeds 100 + i (i = 0 … 99, i.e. 100–199).  Used only by the command
  that produces the reference, ``python -m bench run --profile reference`` (the standard budgets
  on these seeds); no harness accepts them.
* **The nominal evaluation scenario** of a case — the case itself, ``<case>`` or
  ``<case>/nominal``: the fixed setpoint schedule, plant and plant changes the reported nominal
  numbers come from — is never run by a tuning harness, on any seed.  Harnesses tune on the case's
  training episodes (its sampler) or on scenarios that are not the evaluation (case 4's tuning set).
* Seeds 10–99 and ≥ 200 belong to no split: nothing runs them.

Nothing already tuned is re-tuned by this rule; it makes the reported numbers come from seeds no
choice has seen.  The seeds that controllers use *inside* their own design — PID's
``tuning_seed`` (12345) and DDPG's checkpoint-selection set ``SELECT_SEED`` (12345) and held-out
``validate_seed`` (777) — seed draws of the case's *training* sampler, fixed and the same for every
cell; they are not benchmark seeds (they never seed a case, a scenario or a learner) and never
draw the evaluation scenario.

``guard(seeds=..., scenarios=..., case=...)`` is what every tuning harness calls: on a test seed
(or any seed outside the development split) or the nominal evaluation scenario it prints one line
on stderr and exits with status 2.
"""
from __future__ import annotations

import os
import sys
from typing import Any, Iterable, Mapping

__all__ = ["DEV_SEEDS", "TEST_SEEDS", "SPLITS", "ProtocolError", "dev_seeds", "test_seeds", "seeds_of", "split_of",
           "split_label", "is_nominal_scenario", "is_evaluation_case", "violations", "check", "guard", "describe",
           "config_split", "seeds_split", "seeds_by_controller", "format_seeds"]

#: the development split: every seed tuning, selection and harnesses may use
DEV_SEEDS = range(0, 10)
#: the test split: 100 + i; only the reference profile runs them
TEST_SEEDS = range(100, 200)
SPLITS = {"dev": DEV_SEEDS, "test": TEST_SEEDS}
_LABEL = {"dev": "development", "test": "test"}
#: the command that alone may run test seeds (for messages)
REFERENCE_COMMAND = "python -m bench run --profile reference"


class ProtocolError(ValueError):
    """A seed or scenario the protocol does not allow where it was asked for."""


def _count(n: Any, split: str) -> int:
    size = len(SPLITS[split])
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= size:
        first, last = SPLITS[split][0], SPLITS[split][-1]
        raise ProtocolError(f"the {_LABEL[split]} split has {size} seeds ({first}–{last}); asked for {n!r}")
    return n


def dev_seeds(n: int) -> list[int]:
    """The first ``n`` development seeds: 0 … n−1 (n ≤ 10)."""
    return list(DEV_SEEDS[:_count(n, "dev")])


def test_seeds(n: int) -> list[int]:
    """The first ``n`` test seeds: 100 … 100 + n − 1 (n ≤ 100)."""
    return list(TEST_SEEDS[:_count(n, "test")])


def seeds_of(split: str, n: int) -> list[int]:
    """The first ``n`` seeds of ``split`` (``"dev"`` or ``"test"``)."""
    if split not in SPLITS:
        raise ProtocolError(f"unknown split {split!r}; allowed: {list(SPLITS)}")
    return dev_seeds(n) if split == "dev" else test_seeds(n)


def split_of(seed: int) -> str:
    """``"dev"`` or ``"test"``; ``ProtocolError`` for a seed of no split (10–99, ≥ 200, negative)."""
    for name, seeds in SPLITS.items():
        if isinstance(seed, (int,)) and not isinstance(seed, bool) and seed in seeds:
            return name
    raise ProtocolError(f"seed {seed!r} belongs to no split (development: 0–9, test: 100–199)")


def split_label(split: str) -> str:
    return _LABEL.get(split, split)


def is_nominal_scenario(name: str) -> bool:
    """Whether a scenario name is a case's nominal evaluation scenario: a case's name alone
    (``siso``: the case itself) or ``<case>/nominal``."""
    if not isinstance(name, str) or not name:
        return False
    case, sep, tag = name.partition("/")
    return tag == "nominal" if sep else True


def is_evaluation_case(case: Any) -> bool:
    """Whether a case object a harness built (a :class:`plants.Case`, or a stress ``World``) is
    its case's nominal evaluation scenario: the same plant, setpoint schedule, initial state and
    plant changes as ``plants.make_case(case.name)`` (disturbance draws, which the seed sets, aside)."""
    import numpy as np
    import plants
    if getattr(case, "scenario", "nominal") != "nominal":   # a stress world
        return False
    name = getattr(case, "name", None)
    if name not in plants.case_names():
        return False
    ref = plants.make_case(name, seed=getattr(case, "seed", 0))
    a, b = dict(case.describe()), dict(ref.describe())
    a.pop("seed", None), b.pop("seed", None)
    return a == b and np.array_equal(np.asarray(case.x0), np.asarray(ref.x0))


def _as_list(x: Any) -> list:
    if x is None:
        return []
    if isinstance(x, (str, bytes)) or not isinstance(x, Iterable):
        return [x]
    return list(x)


def violations(seeds: Any = None, scenarios: Any = None, case: Any = None) -> list[str]:
    """What a tuning harness may not use, one sentence each (empty: allowed).  ``seeds``: ints;
    ``scenarios``: names (``siso``, ``siso/noise-1``); ``case``: case objects it built."""
    out = []
    for s in _as_list(seeds):
        try:
            split = split_of(int(s)) if not isinstance(s, bool) and int(s) == s else None
        except (ProtocolError, TypeError, ValueError):
            split = None
        if split == "test":
            out.append(f"seed {s} is a test seed ({TEST_SEEDS[0]}–{TEST_SEEDS[-1]}: only `{REFERENCE_COMMAND}` "
                       f"runs them); tuning uses development seeds {DEV_SEEDS[0]}–{DEV_SEEDS[-1]}")
        elif split is None:
            out.append(f"seed {s} is not a development seed ({DEV_SEEDS[0]}–{DEV_SEEDS[-1]}, the only seeds "
                       "tuning may use)")
    for name in _as_list(scenarios):
        if is_nominal_scenario(name):
            c = name.partition("/")[0]
            out.append(f"{name} is the nominal evaluation scenario of case {c} (the reported numbers come from it); "
                       "tune on the case's training episodes or on another scenario")
    for c in _as_list(case):
        if is_evaluation_case(c):
            import plants
            out.append(f"this {c.name} setup is the case's nominal evaluation scenario "
                       f"({plants.make_case(c.name).description}); tune on another scenario")
    return out


def check(seeds: Any = None, scenarios: Any = None, case: Any = None) -> None:
    """``ProtocolError`` (the first violation) if a harness may not use these."""
    v = violations(seeds, scenarios, case)
    if v:
        raise ProtocolError(v[0])


def guard(seeds: Any = None, scenarios: Any = None, case: Any = None, prog: str | None = None) -> None:
    """For tuning harnesses: on a test seed (any seed outside 0–9) or a nominal evaluation
    scenario, print one line on stderr and exit with status 2 (no traceback)."""
    v = violations(seeds, scenarios, case)
    if v:
        name = prog or os.path.basename(sys.argv[0] or "harness")
        more = f" (and {len(v) - 1} more)" if len(v) > 1 else ""
        print(f"{name}: refused by the protocol (bench/protocol.py): {v[0]}{more}", file=sys.stderr)
        sys.stderr.flush()
        raise SystemExit(2)


# --- what a run folder used -----------------------------------------------------------------------

def format_seeds(seeds: Iterable[int]) -> str:
    """``0–2``, ``100–109``, ``0, 2, 5`` (runs of consecutive seeds as ranges)."""
    s = sorted(set(int(x) for x in seeds))
    parts, i = [], 0
    while i < len(s):
        j = i
        while j + 1 < len(s) and s[j + 1] == s[j] + 1:
            j += 1
        parts.append(str(s[i]) if i == j else f"{s[i]}–{s[j]}" if j > i + 1 else f"{s[i]}, {s[j]}")
        i = j + 1
    return ", ".join(parts)


def seeds_by_controller(config: Mapping[str, Any]) -> dict[str, list[int]]:
    """``{controller: sorted seeds}`` of a run's ``config.json``: its ``seeds`` record, else read
    from its planned ``cells`` (folders written before the split was recorded)."""
    rec = config.get("seeds")
    if isinstance(rec, Mapping) and rec:
        return {str(k): sorted(int(s) for s in v) for k, v in rec.items()}
    out: dict[str, set[int]] = {}
    for c in config.get("cells") or []:
        out.setdefault(str(c[1]), set()).add(int(c[2]))
    return {k: sorted(v) for k, v in out.items()}


def _split_or_none(seed: int) -> str:
    try:
        return split_of(seed)
    except ProtocolError:
        return "none"


def seeds_split(seeds: Iterable[int], recorded: str | None = None) -> str:
    """The split a set of seeds belongs to: ``"dev"``, ``"test"``, ``"mixed"`` (they span splits,
    or disagree with the ``recorded`` split) or ``"none"`` (seeds of no split; no seeds and no
    recorded split)."""
    found = {_split_or_none(s) for s in seeds}
    if recorded in SPLITS:
        found.add(recorded)
    if len(found) > 1:
        return "mixed"
    return found.pop() if found else "none"


def config_split(config: Mapping[str, Any]) -> str:
    """The split of a run's ``config.json``: :func:`seeds_split` of its seeds per controller and
    its recorded ``split``."""
    return seeds_split((s for seeds in seeds_by_controller(config).values() for s in seeds), config.get("split"))


def describe(config: Mapping[str, Any]) -> str:
    """One line for a report header: which split the run used and which seeds, per controller.

    e.g. ``Seeds: test split — 100–109 (pid, lmpc, nmpc, ddpg, ddpg_pretrained), 100–104 (td3, sac,
    sb3_ddpg); seeds no tuning or selection has seen (bench/protocol.py).``"""
    from controllers.registry import controller_names
    by = seeds_by_controller(config)
    split = config_split(config)
    registered = controller_names()
    groups: dict[tuple[int, ...], list[str]] = {}
    for ctrl in [n for n in registered if n in by] + sorted(set(by) - set(registered)):   # registry order
        groups.setdefault(tuple(by[ctrl]), []).append(ctrl)
    if len(groups) == 1:
        (seeds, _), = groups.items()
        listing = f"{format_seeds(seeds)} (every controller)"
    else:
        listing = ", ".join(f"{format_seeds(s)} ({', '.join(c)})" for s, c in groups.items())
    why = {"test": "seeds no tuning or selection has seen",
           "dev": "the development seeds, which tuning and selection use (not the sealed test seeds)",
           "mixed": "MIXED splits: do not read these numbers as a test-set result",
           "none": "seeds of neither split"}[split]
    head = f"{split_label(split)} split" if split in SPLITS else ("mixed splits" if split == "mixed" else "no split")
    return f"Seeds: {head} — {listing or 'none'}; {why} (bench/protocol.py)."
