"""Checkpoints: ``torch.save`` of the agent's state dicts, the configuration and the case name.

Written atomically (temporary file, then rename; the temporary is removed if the save fails).  A
checkpoint carries the SHA-256 of its agent state (every tensor and array, in a fixed order) and,
since version 3, the SHA-256 of everything else too (``payload_sha256``: case, configuration,
scaling, training record, learning curve and the ``key`` it was saved under — an agent cache's
training key and code version), so flipped bytes anywhere are found on loading.  Loading checks
the format, the hashes, the key (when the caller names one), the case and the network/state sizes,
and raises ``ValueError`` with a clear message for a corrupt, foreign or mismatched file (never a
bare unpickling error).  Version 2 files (weights hashed, metadata not) still load as a user's
``checkpoint=``; an agent cache asks for a key, which they do not carry, so they are retrained.
"""
from __future__ import annotations

import hashlib
import os
from typing import Any

import numpy as np

import torch

__all__ = ["save_checkpoint", "load_checkpoint", "content_hash", "source_version", "FORMAT", "VERSION"]

FORMAT = "drlpc-ddpg-checkpoint"
VERSION = 3   # 2: with the content hash of the agent state; 3: and of the whole payload, with its key
READABLE = (2, 3)


def content_hash(obj: Any) -> str:
    """SHA-256 of a nested state (dicts by sorted key, sequences in order; tensors and arrays by
    dtype, shape and bytes; other leaves by ``repr``)."""
    h = hashlib.sha256()

    def walk(o: Any) -> None:
        if isinstance(o, dict):
            h.update(b"{")
            for k in sorted(o, key=str):
                h.update(repr(k).encode())
                walk(o[k])
            h.update(b"}")
        elif isinstance(o, (list, tuple)):
            h.update(b"[")
            for v in o:
                walk(v)
            h.update(b"]")
        elif isinstance(o, torch.Tensor):
            t = o.detach().cpu().contiguous()
            h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        elif isinstance(o, np.ndarray):
            a = np.ascontiguousarray(o)
            h.update(f"A{a.dtype}{a.shape}".encode())
            h.update(a.tobytes())
        else:
            h.update(repr(o).encode())

    walk(obj)
    return h.hexdigest()


def _payload_hash(payload: dict) -> str:
    return content_hash({k: v for k, v in payload.items() if k not in ("agent", "payload_sha256")})


def save_checkpoint(path: str, *, agent_state: dict, config: dict, case: str, scaling: dict,
                    info: dict | None = None, learning_curve: list | None = None, key: dict | None = None) -> None:
    """Write ``agent_state`` (networks, Adam, replay), the configuration, the case trained on,
    the scaling, the training record (``info``, ``learning_curve``) and the ``key`` the file
    belongs to (e.g. an agent cache's training key and code version) to ``path``."""
    payload = {"format": FORMAT, "version": VERSION, "case": case, "config": config, "scaling": scaling,
               "agent": agent_state, "agent_sha256": content_hash(agent_state), "info": info or {},
               "learning_curve": learning_curve or [], "key": key or {}}
    payload["payload_sha256"] = _payload_hash(payload)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    tmp = f"{path}.tmp.{os.getpid()}"
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_checkpoint(path: str, *, case: str, ns: int, nu: int, hidden: tuple[int, int],
                    state_error: bool = False, action_map: np.ndarray | None = None,
                    key: dict | None = None) -> dict[str, Any]:
    """Read and validate a checkpoint for ``case`` with state size ``ns``, action size ``nu``,
    hidden layers ``hidden``, state layout ``⟨y, y_sp⟩`` (or ``⟨y, y − y_sp⟩``: ``state_error``),
    (if given) the action map ``u − u_mid = action_map·z`` (``Scaling.M``) and (if given) the
    ``key`` it must have been saved under (a version-3 file only)."""
    if not os.path.isfile(path):
        raise ValueError(f"DDPG checkpoint {path!r} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt, truncated or not a torch file
        raise ValueError(f"DDPG checkpoint {path!r} is corrupt or not a checkpoint: {type(exc).__name__}: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path!r} is not a DDPG checkpoint of this benchmark (format {FORMAT!r})")
    if payload.get("version") not in READABLE:
        raise ValueError(f"DDPG checkpoint {path!r} has version {payload.get('version')!r}, expected one of {READABLE}")
    if payload.get("agent_sha256") != content_hash(payload.get("agent")):
        raise ValueError(f"DDPG checkpoint {path!r} is corrupt: its weights do not match their content hash")
    if payload["version"] >= 3 and payload.get("payload_sha256") != _payload_hash(payload):
        raise ValueError(f"DDPG checkpoint {path!r} is corrupt: its metadata (configuration, training record, "
                         "learning curve or key) do not match their content hash")
    if key is not None:
        if payload["version"] < 3:
            raise ValueError(f"DDPG checkpoint {path!r} has version {payload['version']}, which records no key")
        got = payload.get("key")
        if got != key:
            diff = sorted(k for k in set(key) | set(got or {}) if (got or {}).get(k) != key.get(k))
            raise ValueError(f"DDPG checkpoint {path!r} belongs to another key ({', '.join(diff)} differ: "
                             f"{ {k: (got or {}).get(k) for k in diff} } instead of { {k: key.get(k) for k in diff} })")
    if payload.get("case") != case:
        raise ValueError(f"DDPG checkpoint {path!r} was trained on case {payload.get('case')!r}, not {case!r}")
    cfg = payload.get("config", {})
    got_hidden = tuple(cfg.get("hidden", ()))
    if got_hidden != tuple(hidden):
        raise ValueError(f"DDPG checkpoint {path!r} has hidden layers {got_hidden}, expected {tuple(hidden)}")
    sc = payload.get("scaling", {})
    got_ns, got_nu = len(sc.get("s_centre", [])), len(sc.get("u_mid", []))
    if (got_ns, got_nu) != (ns, nu):
        raise ValueError(f"DDPG checkpoint {path!r} has state/action sizes ({got_ns}, {got_nu}), expected ({ns}, {nu}) "
                         "(e.g. include_disturbances differs)")
    if bool(sc.get("error", False)) != bool(state_error):
        want, got = ("⟨y, y − y_sp⟩", "⟨y, y_sp⟩") if state_error else ("⟨y, y_sp⟩", "⟨y, y − y_sp⟩")
        raise ValueError(f"DDPG checkpoint {path!r} was trained on the state {got}, expected {want} (state_error differs)")
    if action_map is not None:
        got_map = sc.get("u_map")
        got_map = np.diag(sc.get("u_half", [])) if got_map is None else np.asarray(got_map, dtype=float)
        if got_map.shape != np.shape(action_map) or not np.allclose(got_map, action_map, rtol=1e-9, atol=1e-12):
            raise ValueError(f"DDPG checkpoint {path!r} was trained with the action map {got_map.tolist()}, expected "
                             f"{np.asarray(action_map).tolist()} (action_basis or the input bounds differ)")
    return payload


def source_version() -> str:
    """SHA-256 (16 hex) of the sources an agent's training depends on: this package,
    ``controllers/base.py``, ``controllers/matmul.py`` and ``plants/`` (bytes of the ``.py`` files;
    cached per process).
    An agent cache entry records it, so an agent trained by other code is retrained, not reused."""
    global _SOURCE_VERSION
    if _SOURCE_VERSION is None:
        from pathlib import Path
        here = Path(__file__).resolve().parent
        files = sorted(here.glob("*.py")) + [here.parent / "base.py", here.parent / "matmul.py"] \
            + sorted(here.parents[1].glob("plants/*.py"))
        h = hashlib.sha256()
        for p in files:
            h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
        _SOURCE_VERSION = h.hexdigest()[:16]
    return _SOURCE_VERSION


_SOURCE_VERSION: str | None = None
