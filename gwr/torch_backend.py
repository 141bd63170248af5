"""The batched joint-wise distance of :func:`gwr.feedback.joint_errors` in PyTorch (the ``[torch]`` extra).

Same inputs, same semantics, same float64 result as numpy (the tolerance alignment: feet
translation clamped to ``max_shift_px``, lower-body roll clamped to ``max_roll_deg`` or the given
one, then per-joint distances, NaN where a joint is missing), so it can be the ``scorer`` of
:class:`gwr.service.FeedbackService`. It runs on the CPU in float64: the service scores a few
hundred poses per batch, where a GPU's transfer costs more than it saves.

numpy stays the default: ``bench/bench_service.py`` compares the two per batch size. torch is
imported on first use, so importing this module never needs it; :func:`available` tells.
"""
from __future__ import annotations

import importlib
import logging
import math
from typing import Any

import numpy as np

from gwr.body25 import FEET, LOWER_BODY, N_JOINTS
from gwr.feedback import ANCHOR_SCALE_PX
from gwr.params import GWRParams

logger = logging.getLogger(__name__)

INSTALL_HINT = "pip install 'pepper-coach[torch]' (or: pip install torch)"
_state: dict[str, Any] = {}


def _torch() -> Any:
    """The torch module, imported once; ImportError naming the extra when it is not installed."""
    if "torch" not in _state:
        try:
            _state["torch"] = importlib.import_module("torch")
        except ImportError as exc:
            raise ImportError(f"gwr.torch_backend needs PyTorch, which is not installed: {INSTALL_HINT}") from exc
    return _state["torch"]


def available() -> bool:
    """True when torch can be imported."""
    try:
        _torch()
    except ImportError:
        return False
    return True


def _constants(torch: Any) -> tuple[Any, Any]:
    if "foot_mask" not in _state:
        mask = torch.zeros(N_JOINTS, dtype=torch.float64)
        mask[list(FEET)] = 1.0
        _state["foot_mask"] = mask
        _state["lower"] = torch.tensor(list(LOWER_BODY), dtype=torch.long)
    return _state["foot_mask"], _state["lower"]


def joint_errors_torch(observed: np.ndarray, expected: np.ndarray, params: GWRParams,
                       roll: np.ndarray | float | None = None) -> np.ndarray:
    """Per-joint ``d_pose`` in pixels, shape (n, 25); NaN where the joint is missing.

    Parameters
    ----------
    observed : ndarray of shape (n, 25, 3) with confidences, or (n, 25, 2) all present
    expected : ndarray of shape (n, 25, 2)
    params : GWRParams
        ``max_shift_px`` and ``max_roll_deg`` of the tolerance alignment.
    roll : None, float or ndarray of shape (n,), default=None
        Camera roll (radians) to undo; estimated per frame from the lower body when None.
    """
    torch = _torch()
    foot_mask, lower = _constants(torch)
    obs_np = np.ascontiguousarray(observed, dtype=np.float64)
    with torch.inference_mode():
        obs = torch.from_numpy(obs_np)
        exp = torch.from_numpy(np.ascontiguousarray(expected, dtype=np.float64))
        present = obs[..., 2] > 0 if obs.shape[-1] == 3 else torch.ones(obs.shape[:-1], dtype=torch.bool)
        xy = obs[..., :2]
        m = present.to(torch.float64)
        # anchor weights: the seen feet, or every seen joint when fewer than two feet are seen
        w = m * foot_mask
        few = w.sum(dim=1) < 2
        w = torch.where(few[:, None], m, w)
        w = w / w.sum(dim=1, keepdim=True).clamp(min=1.0)
        centre = torch.einsum("nj,njc->nc", w, exp)
        t = torch.einsum("nj,njc->nc", w, xy) - centre
        # one Cauchy reweighting step, as gwr.feedback: a misplaced foot does not move the body
        resid = xy - exp - t[:, None]
        w = w / (1.0 + (resid * resid).sum(dim=2) / ANCHOR_SCALE_PX ** 2)
        w = w / w.sum(dim=1, keepdim=True).clamp(min=1e-12)
        centre = torch.einsum("nj,njc->nc", w, exp)
        t = torch.einsum("nj,njc->nc", w, xy) - centre
        norm = t.norm(dim=1)
        t = t * torch.where(norm > params.max_shift_px, params.max_shift_px / norm.clamp(min=1e-300),
                            torch.ones_like(norm))[:, None]
        b = xy - (t + centre)[:, None]
        if roll is None:
            lm = m[:, lower]
            a = exp[:, lower] - centre[:, None]
            bl = b[:, lower]
            cross = (lm * (a[..., 0] * bl[..., 1] - a[..., 1] * bl[..., 0])).sum(dim=1)
            dot = (lm * (a * bl).sum(dim=2)).sum(dim=1)
            limit = math.radians(params.max_roll_deg)
            angle = torch.atan2(cross, dot).clamp(-limit, limit)
        else:
            angle = torch.as_tensor(np.asarray(roll, dtype=np.float64)).expand(len(obs))
        c, s = torch.cos(angle)[:, None], torch.sin(angle)[:, None]
        dx = c * b[..., 0] + s * b[..., 1] + centre[:, None, 0] - exp[..., 0]
        dy = c * b[..., 1] - s * b[..., 0] + centre[:, None, 1] - exp[..., 1]
        err = torch.sqrt(dx * dx + dy * dy)
        err = torch.where(present, err, torch.full_like(err, math.nan))
        return err.numpy()


__all__ = ["INSTALL_HINT", "available", "joint_errors_torch"]
