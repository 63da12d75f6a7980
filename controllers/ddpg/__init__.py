"""The paper's DDPG process controller (Spielberg et al., §2.2, §4, §5, §8, §9, Table 1).

    >>> from controllers import make_controller
    >>> ctrl = make_controller("ddpg", "siso", profile="quick", seed=0)
    >>> info = ctrl.prepare()          # trains; info["learning_curve"]
    >>> ctrl.reset(); u = ctrl.act(measurement)

Modules: ``config`` (Table 1 dataclass, profiles), ``networks`` (readable autograd reference),
``fast`` (hand-written update, same numbers), ``agent`` (scaling, learning switch, numpy
policy), ``replay`` (§8.5 filter), ``noise`` (OU), ``train`` (Algorithm 1 on training episodes),
``checkpoint``, ``controller`` (the benchmark interface), ``perf`` (throughput benchmark).
"""
from .config import DDPGConfig, PROFILES, profile_changes
from .controller import DDPGController, DDPGPretrainedConfig, DDPGPretrainedController

__all__ = ["DDPGController", "DDPGPretrainedController", "DDPGConfig", "DDPGPretrainedConfig", "PROFILES",
           "profile_changes"]
