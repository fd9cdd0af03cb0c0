"""Checks of numeric parameters given to the importable functions (the CLI checks its options
with ``cli.FiniteFloat``; these guard the same values when the CLI is bypassed).

A NaN compares false with every bound, so ``x > 0`` checks let it through; and a NaN or an
infinity recorded in attrs is not valid JSON. Every float a command uses or records goes
through :func:`check_number`.
"""

from __future__ import annotations

import math

from .errors import InputError


def describe_range(lo: float | None, hi: float | None, lo_open: bool = False, hi_open: bool = False) -> str:
    """``0<x<=1``-style text of a range (click's style)."""
    parts = []
    if lo is not None:
        parts.append(f"{lo:g}{'<' if lo_open else '<='}")
    parts.append("x")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='}{hi:g}")
    return "".join(parts)


def check_number(value, name: str, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
                 hi_open: bool = False, source: str | None = None) -> float:
    """``value`` as a finite float inside the range, or an :class:`InputError` naming ``name``.

    ``source`` (a file) is named before ``name`` when the value came from one.
    """
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(source, name, f"expected a number, got {type(value).__name__} {str(value)[:40]!r}") from None
    if isinstance(value, bool):
        raise InputError(source, name, f"expected a number, got {value!r}")
    if not math.isfinite(x):
        raise InputError(source, name, f"{x!r} is not a finite number (NaN and infinities are refused)")
    if (lo is not None and (x < lo or (lo_open and x == lo))) or (hi is not None and (x > hi or (hi_open and x == hi))):
        raise InputError(source, name, f"{x:g} is not in the range {describe_range(lo, hi, lo_open, hi_open)}")
    return x


# Bounds of the float options, shared by the CLI (cli.FiniteFloat) and the functions they feed.
SIGMA_TRANS_MAX_M = 1.0   # perturb: translation noise beyond a metre is no perturbation of a hand at an object
SIGMA_ROT_MAX = math.pi   # perturb: an axis-angle noise std above pi covers the whole rotation group
SIGMA_POSE_MAX = 10.0     # perturb: MANO pose coefficients (PCA or axis-angle) lie within a few units
GAUSS_SIGMA_MAX = 1000.0  # baseline: frames; scipy builds a kernel of 8 sigma + 1 taps per call
FPS_MAX = 10000.0         # prepare ho3d: source frame rate
LR_MAX = 10.0             # train: Adam learning rate
WEIGHT_DECAY_MAX = 1.0    # train: Adam weight decay
POSTOPT_WEIGHT_MAX = 1e6  # refine: post-optimisation loss weights
