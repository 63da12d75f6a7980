"""The paper's DDPG process controller (Spielberg et al., §2.2, §4, §5, §8, §9, Table 1).

    >>> from controllers import make_controller
    >>> ctrl = make_controller("ddpg", "siso", profile="quick", seed=0)
    >>> info = ctrl.prepare()          # trains; info["learning_curve"]
    >>> ctrl.reset(); u = ctrl.act(measurement)

Modules: ``config`` (Table 1 dataclass, profiles; their history in ``paper/decisions.md``),
``networks`` (readable autograd reference, the policy folding),
``fast`` (hand-written update, same numbers), ``agent`` (scaling, learning switch, numpy
policy), ``replay`` (§8.5 filter), ``noise`` (OU), ``train`` (Algorithm 1 on training episodes),
``checkpoint``, ``controller`` (the benchmark interface), ``perf`` (throughput benchmark).
"""
from .config import CASE_PROFILES, PROFILES, DDPGConfig, changes_from_table1
from .controller import DDPGController

__all__ = ["DDPGController", "DDPGConfig", "PROFILES", "CASE_PROFILES", "changes_from_table1"]
