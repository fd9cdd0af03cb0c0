"""`hoi baseline`: temporal smoothing of a view inside each clip, written as ``predictions/<name>``."""

from __future__ import annotations

import os

from hoidata import Store, __version__
from hoidata import store as st
from hoidata.errors import StoreError
from hoidata.errors import InputError
from hoidata.smoothing import FRAMES, check_params, effective_window, smooth_clip_in_frame

from .framewriter import SplitWriter
from hoidata.progress import progress_bar

PREDICTION_SPECS = {k: st.FRAME_SPECS[k] for k in ("hand/verts", "hand/joints")}


def begin_view(split_group, view: str, attrs: dict, overwrite: bool, store_path: str,
               specs: dict | None = None) -> SplitWriter:
    """Create ``view`` in a split (refusing to replace one without ``overwrite``) and return a
    :class:`SplitWriter` for its per-frame arrays; the view is marked incomplete until
    :func:`end_view`."""
    if view in split_group:
        if not overwrite:
            raise StoreError(f"{store_path}: view {view!r} already exists in {split_group.basename}; "
                             "use --overwrite to replace it")
        st.remove_view(split_group, view)
    vg = split_group.require_group(view)
    vg.attrs.update(st.json_safe({**attrs, "complete": False}))
    return SplitWriter(vg, specs or PREDICTION_SPECS, st.split_chunk(split_group))


def end_view(split_group, view: str, writer: SplitWriter) -> None:
    writer.flush(final=True)
    n, want = writer.total, st.split_frames(split_group)
    if n != want:
        raise RuntimeError(f"view {view!r} got {n} frames, the split has {want}")
    split_group[view].attrs["complete"] = True


def run_baseline(path: str | os.PathLike, *, view: str, method: str, name: str | None = None,
                 splits: list[str] | None = None, sigma: float = 2.0, window: int = 9, polyorder: int = 2,
                 frame: str = "world", overwrite: bool = False) -> dict:
    """Smooth ``view`` clip by clip into ``predictions/<name>`` of each split, in the world's
    frame or (``frame="object"``) in the object's."""
    check_params(method, sigma=sigma, window=window, polyorder=polyorder)  # before the store is opened
    if method == "gaussian":
        sigma = float(sigma)
    if frame not in FRAMES:
        raise StoreError(f"--frame {frame!r}: one of {', '.join(FRAMES)}")
    p = os.fspath(path)
    group = st.open_group(p, mode="r+")  # the outputs' door; the inputs are read through the Store
    store = Store(p, group)  # the same group, checked once by open_group
    splits = splits or st.ground_truth_splits(group)
    for s in splits:
        store.split(s, "hoi baseline writes baselines to compare with the clean hand")
    name = st.check_view_name(method if name is None else name)  # an empty --name is refused
    out_view = f"predictions/{name}"
    if st.view_path(view) == out_view:
        raise StoreError(f"--name {name!r}: would overwrite its own input view")
    opts = {"method": method, "input_view": view, "frame": frame}
    if method == "gaussian":
        opts["sigma_frames"] = sigma
    if method == "savgol":
        opts.update(window=window, polyorder=polyorder)
    # every input read is checked (a missing or damaged chunk is a one-line error naming it), and
    # every split's inputs are looked at before any output view is begun (or replaced)
    inputs = {}
    for s in splits:
        src = store[s].view(view)
        csg = store[s].clean
        lengths = csg["clips/length"][:]
        if method == "savgol" and len(lengths) and effective_window(window, int(lengths.min())) - 1 <= polyorder:
            n = int(lengths.min())
            raise InputError(None, "--window", f"{window}: split {s!r} has a clip of {n} frames, where the window "
                             f"shrinks to {effective_window(window, n)} frames (the largest odd number that fits), "
                             f"which --polyorder {polyorder} fits exactly: that clip would come out unchanged; "
                             "lower --polyorder")
        for arr in PREDICTION_SPECS:  # every chunk present (one listing per array, nothing decoded)
            src[arr].verify()
        if frame == "object":
            csg["object/rotation"].verify()
            csg["object/translation"].verify()
        inputs[s] = (src, csg, csg["clips/start"][:], lengths)
    total = sum(len(store[s]) for s in splits)
    with progress_bar(f"baseline {method}", total, unit="frames") as advance:
        for s in splits:
            sg = group[s]
            src, csg, starts, lengths = inputs[s]
            writer = begin_view(sg, out_view, {"kind": "prediction", "made_by": f"hoi {__version__} baseline",
                                               **opts}, overwrite, p)
            for a, n in zip(starts, lengths):
                sl = slice(int(a), int(a + n))
                pose = ((csg["object/rotation"][sl], csg["object/translation"][sl]) if frame == "object"
                        else (None, None))
                writer.append({arr: smooth_clip_in_frame(src[arr][sl], method, *pose, sigma=sigma, window=window,
                                                         polyorder=polyorder) for arr in PREDICTION_SPECS})
                writer.flush()
                advance(int(n))
            end_view(sg, out_view, writer)
    st.consolidate(p)
    return {"store": p, "view": out_view, "splits": splits, **opts}
