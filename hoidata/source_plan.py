"""What a dataset hands the generic ``hoi prepare`` runner (:class:`SourcePlan`), the
``--split-file`` checks every dataset shares, and the per-worker nearest-point index of a
task's object.

A dataset is one module that builds a :class:`SourcePlan` beside its reader
(:mod:`hoidata.grab_plan`, :mod:`hoidata.ho3d_plan`); ``pipelines.prepare.run_prepare``
turns any plan into a store.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import InputError
from .progress import logger


#: Root groups of a store besides the splits (hoidata/store.py): a split of that name would be
#: written into them, and readers would not list it as a split.
RESERVED_SPLIT_NAMES = ("objects",)


def load_splits(path: str | os.PathLike | None, what: str = "object") -> dict[str, list[str]]:
    """Read a ``--split-file`` JSON file (split -> ``what`` names: objects for GRAB, sequences for
    HO3D); None -> the default split.

    Refused with a one-line :class:`InputError` naming the file and the split: ``{}``, a split
    named twice, a name that is no identifier or is a store group (``objects``), two names that
    differ only in case, a split listing nothing, and a name listed in two splits.
    """
    if path is None:
        return {}

    def no_duplicates(pairs):
        out = {}
        for k, v in pairs:
            if k in out:
                raise InputError(path, k, "split named twice in the file (JSON keeps only the last)")
            out[k] = v
        return out

    try:
        with open(path) as fh:
            data = json.load(fh, object_pairs_hook=no_duplicates)
    except OSError as err:
        raise InputError(path, None, f"cannot read splits file: {err.strerror or err}") from None
    except ValueError as err:
        raise InputError(path, None, f"not JSON: {err}") from None
    if not isinstance(data, dict) or not all(isinstance(v, list) and all(isinstance(x, str) for x in v)
                                             for v in data.values()):
        raise InputError(path, None, f"expected a JSON object mapping split name -> list of {what} names")
    if not data:
        raise InputError(path, None, f"no splits (an empty object); list {what} names per split, or leave "
                                     "--split-file out for the default split")
    check_splits(data, path, what)
    return {k: list(v) for k, v in data.items()}


def check_splits(data: dict, source: str | os.PathLike = "splits", what: str = "object") -> None:
    """The checks of :func:`load_splits` on a split mapping (also run on ``PrepareParams.splits``
    given through the Python API)."""
    owner: dict[str, str] = {}
    folded: dict[str, str] = {}
    for name, names in data.items():
        if not name.isidentifier():
            raise InputError(source, name, "split names must be simple identifiers (train, val, test, ...)")
        if name in RESERVED_SPLIT_NAMES:
            raise InputError(source, name, f"the name of the store's {name}/ group; name the split otherwise")
        if name.lower() in folded:
            raise InputError(source, name, f"differs from split {folded[name.lower()]!r} only in case (one folder "
                                           "on case-insensitive file systems)")
        folded[name.lower()] = name
        if not isinstance(names, (list, tuple)) or not all(isinstance(x, str) for x in names):
            raise InputError(source, name, f"expected a list of {what} names")
        if not names:
            raise InputError(source, name, f"lists no {what}s")
        for x in names:
            if owner.get(x, name) != name:
                raise InputError(source, name, f"{what} {x!r} is also in split {owner[x]!r}: each {what} "
                                               "belongs to one split")
            owner[x] = name


def check_split_coverage(splits: dict[str, list[str]], found, what: str = "object") -> None:
    """``--split-file`` against the names the source holds: a split none of whose names is there
    would be empty, a one-line :class:`InputError`; names that are not there are one warning
    line per split (a split file shared by several roots or ``--subjects`` may list more)."""
    found = set(found)
    for split, names in (splits or {}).items():
        unknown = [n for n in names if n not in found]
        if len(unknown) == len(names):
            have = ", ".join(sorted(found)[:12]) + (", ..." if len(found) > 12 else "")
            raise InputError("--split-file", split, f"names no {what} of this source ({', '.join(unknown[:6])}"
                                                f"{', ...' if len(unknown) > 6 else ''}); {what}s here: {have}")
        if unknown:
            logger.warning(f"warning: --split-file: split {split!r}: {len(unknown)} {what}(s) not in this source, "
                           f"ignored: {', '.join(unknown[:6])}{', ...' if len(unknown) > 6 else ''}")


@dataclass
class SourcePlan:
    """What a dataset reader hands the generic prepare runner.

    ``dataset``: the store's ``dataset`` attr (``synthetic`` instead when ``root``, the source
    root found, holds hoi's synthetic marker); ``source``: the root as given, resolved;
    ``items``: one task dict per source unit (a GRAB file, an HO3D sequence), each with at
    least ``split``, ``object`` and ``label`` (shown in skip lists), in a fixed order;
    ``mesh(object) -> (V, F, rel_path)``; ``task_fn(task) -> list[HandFrames]`` runs on the
    workers; ``template(meta) -> (778, 3)`` gives a record's MANO template (for the
    sequences table); ``param_attrs`` describe ``hand/params``; ``attrs`` are extra root attrs.
    ``extra_splits`` maps the name of a split without hand ground truth to ``{"specs": its
    per-frame arrays, "attrs": its group attrs, "array_attrs": {array: attrs to update}}``;
    its items come after every ground-truth item, and objects only it uses get the object
    entries after the ground-truth splits' ones (so those splits do not change).

    The runner adds to each task ``params`` (the ``PrepareParams``), ``entries`` and
    ``points`` (per hand: the object entry and its local points ``(P, 3)``, the mirrored
    entry for a left hand) and, on dask, ``graphs`` (per hand: the object's triangulation,
    see :func:`object_index`).
    """

    dataset: str
    root: Path
    source_layout: str
    source: str
    items: list
    excluded: list
    mesh: Callable
    task_fn: Callable
    template: Callable
    pose_dim: int
    param_attrs: dict
    attrs: dict
    models: dict
    extra_splits: dict = field(default_factory=dict)


@functools.lru_cache(maxsize=64)
def _tree(points_bytes: bytes):
    from .features import object_tree

    return object_tree(np.frombuffer(points_bytes, dtype=np.float32).reshape(-1, 3))


def object_index(task: dict, hand: str):
    """The nearest-point index of the task's object for ``hand`` (kept per worker), with the
    object's Delaunay triangulation when the client had it computed once for the whole run
    (``task["graphs"]``) instead of once per worker."""
    index = _tree(task["points"][hand].tobytes())
    graph = task.get("graphs", {}).get(hand)
    if graph is not None:
        index.use_graph(graph)
    return index
