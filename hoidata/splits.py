"""The default split of GRAB by object: TOCH's and HST-Net's (docs/formats.md).

``hoi prepare grab`` without ``--split-file`` and the synthetic GRAB generator
(:mod:`hoidata.synth.grab`) both use it; every object not named here is train.
"""

from __future__ import annotations

GRAB_TEST_OBJECTS: tuple[str, ...] = ("mug", "wineglass", "camera", "binoculars", "fryingpan", "toothpaste")
GRAB_VAL_OBJECTS: tuple[str, ...] = ("apple", "toothbrush", "elephant", "hand")
#: split -> objects, for the splits that are not train.
GRAB_SPLITS: dict[str, tuple[str, ...]] = {"test": GRAB_TEST_OBJECTS, "val": GRAB_VAL_OBJECTS}


def grab_split_of(name: str) -> str:
    """``"test"``, ``"val"`` or ``"train"`` for a GRAB object name under the default split."""
    for split, names in GRAB_SPLITS.items():
        if name in names:
            return split
    return "train"
