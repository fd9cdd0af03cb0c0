"""Checkpoints of a training run: load one safely, rebuild its model.

A checkpoint (``RUN/last.pt``, ``RUN/best.pt``, written by :mod:`hstnet.train`) is a dict:
``model`` (state dict), ``model_name`` and ``model_config`` (what :func:`hstnet.registry.build_model`
builds), ``template`` (the rest hand, ``(778, 3)``, metres), ``train_config`` (the run's
:class:`hstnet.train.TrainConfig` as a dict) and the optimiser and RNG state of the run. A run
trained with ``--ema`` holds the average of its weights as ``model`` and the trained weights as
``train_model``, which only ``--resume`` reads.
Files are read with torch's restricted unpickler only (``weights_only=True``); the model's
config is checked against its weights before anything is allocated. An HST-Net config
written with the switches ``residual``, ``base_sigma`` and ``base_mix`` (no ``base``) is read
as the ``base`` they describe (:func:`hstnet_config`).
"""

from __future__ import annotations

import math
import os
import re

import torch

from hoidata.errors import HoiError

from .registry import build_model


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Load a checkpoint with torch's restricted unpickler (``weights_only=True``)."""
    try:
        ckpt = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise HoiError(f"{path}: checkpoint does not exist") from None
    except Exception as err:
        text = " ".join(str(err).split())
        refused = re.search(r"GLOBAL ([\w.]+)", text)  # torch names the global its unpickler refused
        if refused:
            raise HoiError(f"{path}: pickled global {refused.group(1)}: refused, not a hoi checkpoint "
                           "(nothing in the file was run)") from None
        why = re.search(r"WeightsUnpickler error: (.*)", text)  # the reason, past torch's advice on weights_only
        raise HoiError(f"{path}: not a hoi checkpoint ({type(err).__name__}: "
                       f"{(why.group(1) if why else text)[:200]})") from None
    if not isinstance(ckpt, dict):
        raise HoiError(f"{path}: not a hoi checkpoint (holds a {type(ckpt).__name__}, not a dict)")
    return ckpt


#: Bytes a checkpoint's model may take beyond its saved weights (buffers that are not
#: saved, e.g. position encodings of ``window x d_model``): 256 MiB.
MODEL_SLACK_BYTES = 256 << 20


def _shape(t) -> tuple:
    return tuple(int(s) for s in t.shape)


def _check_config_fits_weights(ckpt: dict, config: dict, path) -> None:
    """Build the checkpoint's model on torch's ``meta`` device (no memory) and compare it with
    the saved weights: the same tensor names and shapes, and no more bytes than the weights
    plus :data:`MODEL_SLACK_BYTES`. So a ``model_config`` asking for a model far larger than
    its weights (d_model 16384: ~17 GB) is refused before anything is allocated.

    A model that cannot be built on ``meta`` (a plugin doing real arithmetic in its
    constructor) is left to the ordinary build and ``load_state_dict``.
    """
    weights = ckpt["model"]
    if not isinstance(weights, dict) or not all(isinstance(v, torch.Tensor) for v in weights.values()):
        raise HoiError(f"{path}: field 'model': not a state dict of tensors ({type(weights).__name__})")
    for key, value in config.items():  # NaN builds a model (scale, radii) that predicts NaN
        for v in value if isinstance(value, (list, tuple)) else [value]:
            if isinstance(v, float) and not math.isfinite(v):
                raise HoiError(f"{path}: field 'model_config': {key} is {value!r}, not a finite number")
    template = ckpt["template"]
    if isinstance(template, torch.Tensor):
        template = template.to("meta")
    name = ckpt["model_name"]
    try:
        with torch.device("meta"):
            meta, _ = build_model(name, config, template)
    except (KeyError, TypeError, ValueError, AssertionError) as err:  # torch asserts e.g. d_model % heads
        raise HoiError(f"{path}: field 'model_config': does not build a {name} model "
                       f"({type(err).__name__}: {' '.join(str(err).split())[:160]})") from None
    except Exception:  # noqa: BLE001 - not buildable without real tensors: the real build decides
        return
    want = {k: _shape(v) for k, v in meta.state_dict().items()}
    have = {k: _shape(v) for k, v in weights.items()}
    fields = "field 'model_config' does not fit the weights in field 'model'"
    for key in want:
        if key in have and want[key] != have[key]:
            raise HoiError(f"{path}: {fields}: {key} is {list(want[key])} by the config, "
                           f"{list(have[key])} in the weights")
    missing = [k for k in want if k not in have]
    extra = [k for k in have if k not in want]
    if missing or extra:
        what = (f"{len(missing)} tensors the config needs are missing (first {missing[0]})" if missing
                else f"{len(extra)} tensors are not in the config's model (first {extra[0]})")
        raise HoiError(f"{path}: {fields}: {what}")
    need = sum(t.numel() * t.element_size() for t in list(meta.parameters()) + list(meta.buffers()))
    held = sum(t.numel() * t.element_size() for t in weights.values())
    if need > held + MODEL_SLACK_BYTES:
        raise HoiError(f"{path}: field 'model_config': builds a model of {need / 1e6:,.0f} MB from "
                       f"{held / 1e6:,.1f} MB of weights (refused before building it)")


#: The HST-Net switches that ``HSTNetConfig.base`` replaces, with the defaults they had.
_SWITCHES = {"residual": True, "base_sigma": 0.0, "base_mix": False}


def hstnet_config(config: dict, path: str = "checkpoint") -> dict:
    """A checkpoint's HST-Net ``model_config`` as the fields of :class:`hstnet.model.HSTNetConfig`.

    Keys it lacks take the dataclass defaults (the behaviour it was trained with), not a
    preset's. A config with the switches ``residual``, ``base_sigma``, ``base_mix`` and no
    ``base`` gets the base they computed: ``residual=False`` -> ``"none"``; else
    ``base_mix=True`` -> ``"mix"``; else ``base_sigma > 0`` -> ``"lowpass"`` with that sigma;
    else ``"input"`` (docs/hstnet.md). The network it builds has the same tensors and
    outputs as the one the checkpoint was written from.
    """
    from .model import HSTNetConfig

    config = dict(config)
    if "base" not in config and any(k in config for k in _SWITCHES):
        residual, sigma, mix = (config.pop(k, default) for k, default in _SWITCHES.items())
        if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or not math.isfinite(sigma):
            raise HoiError(f"{path}: field 'model_config': base_sigma is {sigma!r}, not a finite number")
        if mix and not residual:
            raise HoiError(f"{path}: field 'model_config': base_mix=True with residual=False builds no HST-Net")
        base = "none" if not residual else "mix" if mix else "lowpass" if sigma > 0 else "input"
        config.update(base=base, base_sigma=sigma if base == "lowpass" else None)
    return {**HSTNetConfig().to_dict(), **config}


def model_from_checkpoint(ckpt: dict, path: str = "checkpoint"):
    """Rebuild the model of a checkpoint and load its weights."""
    for key in ("model_name", "model_config", "model", "template"):
        if key not in ckpt:
            raise HoiError(f"{path}: field {key!r}: missing (not a hoi training checkpoint)")
    template = ckpt["template"]
    from .registry import available_models

    if ckpt["model_name"] not in available_models():
        raise HoiError(f"{path}: field 'model_name': {ckpt['model_name']!r} is not a registered model "
                       f"(available: {', '.join(sorted(available_models()))})")
    config = dict(ckpt["model_config"])
    if ckpt["model_name"] == "hstnet":
        config = hstnet_config(config, path)
    _check_config_fits_weights(ckpt, config, path)
    try:
        model, _ = build_model(ckpt["model_name"], config, template)
    except (KeyError, TypeError, ValueError, AssertionError) as err:
        raise HoiError(f"{path}: field 'model_config': does not build a {ckpt['model_name']} model "
                       f"({type(err).__name__}: {' '.join(str(err).split())[:160]})") from None
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as err:
        raise HoiError(f"{path}: field 'model': weights do not fit the {ckpt['model_name']} config "
                       f"({' '.join(str(err).split())[:160]})") from None
    return model
