"""The names of this room, in one place: every controller the bench can run (SPEC §7).

An entry maps a bench name to a controller class (``"module:Class"``, imported only when used, so
that e.g. torch loads only for DDPG) and optional configuration overrides (a *variant* such as
``ddpg_pretrained``).  What a controller *is* — ``name``, ``config_class``, ``deterministic``,
``learns_online``, ``label`` and ``color`` for figures — is declared once, on its class
(:class:`controllers.base.Controller`); an entry may override the label and colour of a variant.

A controller outside this package joins by its import path: ``resolve("mypkg.module:MyController")``
(what ``python -m bench run --controller mypkg.module:MyController`` does) registers it under its
class's ``name``.
"""
from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass, field
from typing import Any, Mapping

from .base import Controller

__all__ = ["ControllerEntry", "REGISTRY", "register_controller", "resolve", "controller_names", "entry", "PAPER_AGENT",
           "PAPER_AGENT_PRETRAINED"]

#: colours for controllers that declare none (figures), in order of registration
_PALETTE = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray", "gold", "navy", "teal")


@dataclass(frozen=True)
class ControllerEntry:
    """A registered controller: bench ``name``, ``target`` ``"module:Class"`` and config ``options``.

    ``needs_pretrain_case``: the entry only runs on cases that name a ``pretrain_case`` (the
    case-4 variant pretrained offline, SPEC §2)."""

    name: str
    target: str
    options: Mapping[str, Any] = field(default_factory=dict)
    label: str | None = None
    color: str | None = None
    needs_pretrain_case: bool = False
    #: the benchmark suites whose ``--all``/``--suite`` runs include the entry ("nominal": the
    #: classical controllers and the paper's DDPG, also run on every stress scenario; "drl": the
    #: modern DRL rows of ``--suite drl``)
    suites: tuple[str, ...] = ("nominal",)

    def cls(self) -> type[Controller]:
        return _import_class(self.target)

    @property
    def deterministic(self) -> bool:
        """The result does not depend on the seed (beyond the case's own disturbance seed)."""
        return bool(getattr(self.cls(), "deterministic", False))

    @property
    def cpu_independent(self) -> bool:
        """The numbers are the same on every CPU model: a deterministic controller (to rounding
        noise) or a learner that declares ``cpu_independent`` (bit for bit)."""
        return self.deterministic or bool(getattr(self.cls(), "cpu_independent", False))

    @property
    def learns_online(self) -> bool:
        return bool(getattr(self.cls(), "learns_online", False))

    @property
    def display_label(self) -> str:
        return self.label or getattr(self.cls(), "label", None) or self.name

    @property
    def display_color(self) -> str:
        if self.color:
            return self.color
        own = getattr(self.cls(), "color", None)
        if own:
            return own
        uncoloured = [n for n, e in REGISTRY.items() if not e.color and not getattr(e.cls(), "color", None)]
        return _PALETTE[uncoloured.index(self.name) % len(_PALETTE)] if self.name in uncoloured else _PALETTE[0]

    def applies_to(self, case: Any) -> bool:
        """Whether the entry runs on ``case`` (a :class:`plants.Case`)."""
        return not self.needs_pretrain_case or getattr(case, "pretrain_case", None) is not None

    def config_fields(self) -> set[str]:
        cfg = getattr(self.cls(), "config_class", None)
        return {f.name for f in dataclasses.fields(cfg)} if cfg is not None and dataclasses.is_dataclass(cfg) else set()


#: bench name -> entry, in registration order (the order of tables and figures)
REGISTRY: dict[str, ControllerEntry] = {}


def register_controller(name: str, target: str, *, options: Mapping[str, Any] | None = None,
                        label: str | None = None, color: str | None = None, needs_pretrain_case: bool = False,
                        suites: tuple[str, ...] = ("nominal",), replace: bool = False) -> ControllerEntry:
    """Register controller ``name`` → ``target`` (``"module:Class"``); returns the entry."""
    if not isinstance(name, str) or not name or "__" in name or "/" in name or ":" in name:
        raise ValueError(f"controller name must be a non-empty string without '__', '/' or ':', got {name!r}")
    if name in REGISTRY and not replace and REGISTRY[name].target != target:
        raise ValueError(f"controller name {name!r} is already registered for {REGISTRY[name].target}")
    e = ControllerEntry(name, target, dict(options or {}), label, color, needs_pretrain_case, tuple(suites))
    REGISTRY[name] = e
    return e


def controller_names() -> tuple[str, ...]:
    return tuple(REGISTRY)


def entry(name: str) -> ControllerEntry:
    """The entry of a registered name (``ValueError`` naming the allowed ones otherwise)."""
    if name not in REGISTRY:
        raise ValueError(f"unknown controller {name!r}; allowed: {list(REGISTRY)} or module:Class")
    return REGISTRY[name]


def resolve(spec: str) -> ControllerEntry:
    """A registered name, ``"family:ARG"`` or ``"module:Class"``.

    ``family:ARG`` (no dot before the colon): ``family`` is a registered name whose configuration
    has an ``algo`` field, e.g. ``sb3:PPO`` — the entry of ``family`` with ``algo=ARG``, registered
    as ``<family>_<arg>`` (``sb3_ppo``; a registered entry with the same target and options is
    returned instead, e.g. ``sb3:TD3`` → ``td3``).  The configuration class checks ``ARG``
    (``ValueError`` in one line).  That name resolves later too (a worker, ``report``).

    ``module:Class`` of a :class:`Controller` subclass is registered under the class's ``name``
    (its class name when it declares none)."""
    if isinstance(spec, str) and spec in REGISTRY:
        return REGISTRY[spec]
    family_arg = _family_spec(spec)
    if family_arg is not None:
        return _register_family(*family_arg)
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise ValueError(f"unknown controller {spec!r}; allowed: {list(REGISTRY)}, family:ALGO or module:Class")
    cls = _import_class(spec)
    name = cls.__dict__.get("name") or cls.__name__
    if name in REGISTRY and REGISTRY[name].target != spec:
        raise ValueError(f"controller {spec} is named {name!r}, which is already registered for "
                         f"{REGISTRY[name].target}; give the class another name attribute")
    return register_controller(name, spec)


def _algo_family(name: str) -> ControllerEntry | None:
    """The registered entry ``name`` if its configuration has an ``algo`` field that the entry
    leaves open (``sb3``, not ``td3``)."""
    e = REGISTRY.get(name)
    return e if e is not None and "algo" not in e.options and "algo" in e.config_fields() else None


def _family_spec(spec: Any) -> tuple[ControllerEntry, str] | None:
    """``(family entry, ARG)`` of ``family:ARG`` — or of a name ``family_arg`` that such a spec
    registered (so that it resolves in another process) — else None."""
    if not isinstance(spec, str):
        return None
    if spec.count(":") == 1:
        family, arg = spec.split(":")
        if "." in family:
            return None     # module:Class
    elif "_" in spec and ":" not in spec:
        family, arg = spec.split("_", 1)
    else:
        return None
    e = _algo_family(family)
    return (e, arg) if e is not None and arg else None


def _register_family(family: ControllerEntry, arg: str) -> ControllerEntry:
    cfg_cls = family.cls().config_class
    try:
        algo = cfg_cls(**{**family.options, "algo": arg}).algo     # the config class validates (and spells) it
    except (TypeError, ValueError) as exc:
        raise ValueError(f"controller {family.name}:{arg}: {exc}") from None
    options = {**family.options, "algo": algo}
    for e in REGISTRY.values():
        if e.target == family.target and dict(e.options) == options:
            return e
    used = {e.display_color for e in REGISTRY.values()}
    colour = next((c for c in _PALETTE if c not in used), None)    # a colour no entry has yet
    return register_controller(f"{family.name}_{str(algo).lower()}", family.target, options=options,
                               color=colour, suites=family.suites)


def _import_class(target: str) -> type[Controller]:
    module, _, attr = target.partition(":")
    if not module or not attr:
        raise ValueError(f"controller {target!r} must be given as module:Class")
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f"controller {target}: cannot import module {module!r} ({exc})") from None
    cls = getattr(mod, attr, None)
    if cls is None:
        raise ValueError(f"controller {target}: module {module!r} has no attribute {attr!r}")
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ValueError(f"controller {target}: {attr} is not a subclass of controllers.base.Controller")
    return cls


# --- the benchmark's own controllers --------------------------------------------------------------
#: the tuned PID: the ``pid`` row, and the base that residual RL corrects (controllers/shaping.py,
#: which builds it by this name, so no family imports another)
TUNED_PID = register_controller("pid", "controllers.pid:PIDController").name
register_controller("lmpc", "controllers.mpc:LinearMPC")
register_controller("nmpc", "controllers.mpc:NonlinearMPC")
#: the paper's agent and its case-4 variant pretrained offline (the paper reproduction report's rows)
PAPER_AGENT_TARGET = "controllers.ddpg:DDPGController"
PAPER_AGENT = register_controller("ddpg", PAPER_AGENT_TARGET).name
PAPER_AGENT_PRETRAINED = register_controller("ddpg_pretrained", "controllers.ddpg:DDPGController",
                                             options={"variant": "pretrained"}, color="tab:orange",
                                             needs_pretrain_case=True).name
#: the paper's DDPG trained with domain randomisation (gain and dynamics × U[0.85, 1.15] per training
#: episode, a range that holds none of the stress suite's mismatch levels): the variant aimed at
#: model mismatch; run it by name (it is in no default suite: its trainings are the nominal DDPG's again)
register_controller("ddpg_dr", "controllers.ddpg:DDPGController",
                    options={"randomize_gain": 0.15, "randomize_time": 0.15}, label="ddpg_dr", color="tab:brown",
                    suites=("variants",))
#: the paper's DDPG that also observes the error integral and its last input change, trained with the
#: same domain randomisation as ``ddpg_dr`` (controllers/shaping.py): the paper's agent given the means
#: to remove an offset; a DRL row (``--suite drl``)
register_controller("ddpg_integral", PAPER_AGENT_TARGET,
                    options={"integral": 20.0, "randomize_gain": 0.15, "randomize_time": 0.15},
                    label="DDPG + error integral", color="darkred", suites=("drl",))
#: Stable-Baselines3 agents (controllers/sb3), the rows of ``--suite drl``: SB3's off-policy
#: continuous-action agents.  ``sb3`` takes any algorithm (``algo=``, or ``--controller sb3:ALGO``)
#: and is in no suite (its default, TD3, is the ``td3`` row)
register_controller("sb3", "controllers.sb3:SB3Controller", color="tab:gray", suites=())
register_controller("td3", "controllers.sb3:SB3Controller", options={"algo": "TD3"}, label="TD3 (SB3)", color="black",
                    suites=("drl",))
register_controller("sac", "controllers.sb3:SB3Controller", options={"algo": "SAC"}, label="SAC (SB3)",
                    color="magenta", suites=("drl",))
register_controller("sb3_ddpg", "controllers.sb3:SB3Controller", options={"algo": "DDPG"}, label="DDPG (SB3)",
                    color="darkgoldenrod", suites=("drl",))
#: residual RL on the tuned PID (controllers/shaping.py): TD3 learns a correction of at most
#: 10 % of the half input span added to the ``pid`` row's action; the PID keeps its integral action
register_controller("td3_residual", "controllers.sb3:SB3Controller", options={"algo": "TD3", "residual": 0.1},
                    label="TD3 residual on PID", color="teal", suites=("drl",))
#: the ``td3`` row's siso model on plant_change, learning on through SB3's own learn loop during the run
#: (controllers/sb3/online.py): the SB3 counterpart of the paper's online DDPG
register_controller("td3_online", "controllers.sb3:SB3Controller", options={"algo": "TD3", "online": True},
                    label="TD3 (SB3), online", color="dimgray", needs_pretrain_case=True, suites=("drl",))
#: TD3 that also observes the error integral (time constant 20 samples, conditional integration)
#: and its last input change, trained with domain randomisation (controllers/shaping.py)
register_controller("td3_integral", "controllers.sb3:SB3Controller",
                    options={"algo": "TD3", "integral": 20.0, "randomize_gain": 0.15, "randomize_time": 0.15},
                    label="TD3 + error integral", color="indigo", suites=("drl",))
#: RL that tunes the PID: TD3 schedules multipliers on the tuned PID's gains within their verified
#: stable range (controllers/shaping.py, controllers/pid/schedule.py)
register_controller("td3_pid_gains", "controllers.sb3:SB3Controller", options={"algo": "TD3", "pid_gains": 2.0},
                    label="TD3-tuned PID", color="slateblue", suites=("drl",))



def paper_agent_config() -> type:
    """The configuration class of the paper's agent (Table 1 and the profiles: what the paper
    reproduction report compares with), whatever entry ``PAPER_AGENT`` names at run time."""
    return _import_class(PAPER_AGENT_TARGET).config_class


#: the names registered by this module (everything else was added at run time: a user's
#: ``module:Class`` or a ``family:ARG`` entry — the bench records those in the run folder)
BUILTIN = frozenset(REGISTRY)
