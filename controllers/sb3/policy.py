"""The deterministic policy of a trained SB3 model as a numpy forward pass.

The weights are copied out of the model's torch modules once; ``NumpyPolicy(obs)`` then returns
what ``model.predict(obs, deterministic=True)`` returns (to float rounding, ≈ 1e−7):

* TD3 / DDPG (``TD3Policy``): the actor MLP ending in tanh, then SB3's ``unscale_action`` from
  [−1, 1] to the action Box;
* SAC (``SACPolicy``): the latent MLP, the mean layer, tanh (the mean of the squashed Gaussian),
  then ``unscale_action``;
* PPO / A2C (``ActorCriticPolicy``): the policy MLP and the action layer — the Gaussian's mean —
  then, as SB3's ``predict`` does, clipped to the action Box.

Observations are cast to float32 as SB3 does (``preprocess_obs``, no scaling for a flat Box) and
the layers run in float64.  Policies with gSDE, images or another feature extractor than
``FlattenExtractor`` are refused (``ValueError``).

The same bits on every x86-64 CPU: the products go through ``controllers.matmul`` (one fused
multiply–add chain per element, not OpenBLAS, which picks its kernel by CPU model) and tanh,
exp and expm1 are libm's, element by element (``math``; numpy's SIMD loops for them have
AVX-512-specific code); the rest is exact element-wise arithmetic (max, +, ×, clip).
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from ..matmul import gemm

__all__ = ["NumpyPolicy", "from_model"]

def _elementwise(f: Callable[[float], float]) -> Callable[[np.ndarray], np.ndarray]:
    """``f`` (a libm function of :mod:`math`) applied to each element of a 1-D float64 array."""
    return lambda h: np.array([f(v) for v in h.tolist()], dtype=np.float64)


_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "ReLU": lambda h: np.maximum(h, 0.0),
    "Tanh": _elementwise(math.tanh),
    "Identity": lambda h: h,
    "Sigmoid": _elementwise(lambda v: 1.0 / (1.0 + math.exp(-v))),
    "ELU": _elementwise(lambda v: v if v > 0 else math.expm1(v)),
    "LeakyReLU": lambda h: np.where(h > 0, h, 0.01 * h),
}


class NumpyPolicy:
    """``obs -> action`` (the model's action-space units) through plain numpy layers."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray] | str], low: np.ndarray, high: np.ndarray,
                 squash: bool) -> None:
        self.layers = layers            # (W (out, in), b) affine layers or activation names, in order
        self.low, self.high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        self.squash = squash            # True: output in [−1, 1], unscaled to the Box; False: clipped to it
        # fuse each affine layer with the activations that follow it; the weights are kept
        # transposed (in, out), so ``h (1, in) @ Wᵀ`` runs on full vector tiles
        self._dense: list[tuple[np.ndarray, np.ndarray, list[str]]] = []
        for layer in layers:
            if isinstance(layer, str):
                if not self._dense:
                    raise ValueError(f"an SB3 policy that starts with {layer} is not exported to numpy")
                self._dense[-1][2].append(layer)
            else:
                W = np.asarray(layer[0], dtype=np.float64)
                self._dense.append((np.ascontiguousarray(W.T), np.asarray(layer[1], dtype=np.float64), []))

    @property
    def n_in(self) -> int:
        first = next(layer for layer in self.layers if not isinstance(layer, str))
        return first[0].shape[1]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        h = np.asarray(obs, dtype=np.float32).astype(np.float64).reshape(1, -1)
        for Wt, b, acts in self._dense:
            y = np.empty((1, Wt.shape[1]), np.float64)
            gemm(h, Wt, y)
            h = y[0]
            h += b
            for a in acts:
                if a == "ReLU":
                    np.maximum(h, 0.0, out=h)
                else:
                    h = _ACTIVATIONS[a](h)
            h = h.reshape(1, -1)
        h = h[0]
        if self.squash:
            return self.low + 0.5 * (h + 1.0) * (self.high - self.low)
        return np.clip(h, self.low, self.high)


def _layers_of(modules: Any) -> list[tuple[np.ndarray, np.ndarray] | str]:
    """Affine layers and activations of an ``nn.Sequential`` (or a list of modules)."""
    from torch import nn
    out: list[tuple[np.ndarray, np.ndarray] | str] = []
    for m in modules:
        if isinstance(m, nn.Sequential):
            out.extend(_layers_of(m))
        elif isinstance(m, nn.Linear):
            W = m.weight.detach().cpu().numpy().astype(np.float64)
            b = (m.bias.detach().cpu().numpy().astype(np.float64) if m.bias is not None else np.zeros(W.shape[0]))
            out.append((np.ascontiguousarray(W), b))
        elif isinstance(m, nn.Flatten):
            continue
        elif type(m).__name__ in _ACTIVATIONS and not (isinstance(m, nn.LeakyReLU) and m.negative_slope != 0.01) \
                and not (isinstance(m, nn.ELU) and m.alpha != 1.0):
            out.append(type(m).__name__)
        else:
            raise ValueError(f"cannot export layer {m!r} of an SB3 policy to numpy")
    return out


def _check_extractor(extractor: Any, what: str) -> None:
    from stable_baselines3.common.torch_layers import FlattenExtractor
    if not isinstance(extractor, FlattenExtractor):
        raise ValueError(f"{what}: only SB3's FlattenExtractor (flat Box observations) is exported to numpy, "
                         f"got {type(extractor).__name__}")


def from_model(model: Any) -> NumpyPolicy:
    """The deterministic policy of ``model`` (an SB3 algorithm on a flat Box observation and Box
    action space) as a :class:`NumpyPolicy`."""
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy
    policy = model.policy
    space = policy.action_space
    if not isinstance(space, spaces.Box):
        raise ValueError(f"the model's action space is {space}, not a Box")
    if getattr(policy, "use_sde", False):
        raise ValueError("policies with gSDE (use_sde=True) are not exported to numpy")
    name = type(model).__name__
    if isinstance(policy, TD3Policy):
        _check_extractor(policy.actor.features_extractor, name)
        layers, squash = _layers_of(policy.actor.mu), True
    elif isinstance(policy, SACPolicy):
        _check_extractor(policy.actor.features_extractor, name)
        layers, squash = _layers_of(list(policy.actor.latent_pi) + [policy.actor.mu]) + ["Tanh"], True
    elif isinstance(policy, ActorCriticPolicy):
        _check_extractor(policy.pi_features_extractor, name)
        if policy.squash_output:
            raise ValueError(f"{name}: squashed actor-critic policies are not exported to numpy")
        layers = _layers_of(list(policy.mlp_extractor.policy_net) + [policy.action_net])
        squash = False
    else:
        raise ValueError(f"cannot export a {type(policy).__name__} ({name}) to numpy")
    return NumpyPolicy(layers, space.low, space.high, squash)
