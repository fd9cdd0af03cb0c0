"""Reading GRAB: the root layout, sequence npz files, meshes (docs/formats.md).

GRAB's ``.npz`` files hold each top-level key as a 0-d object array, i.e. a pickle.
Pickles are untrusted, so :func:`hoidata.npz.load_npz` reads object members through the
restricted unpickler (numpy arrays and builtins only) instead of
``np.load(allow_pickle=True)``, under the bounds :data:`GRAB_LIMITS`. Every problem is an
:class:`InputError` naming the file and the field (``rhand.params.hand_pose``).
"""

from __future__ import annotations

import errno
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .npz import NpzLimits, load_npz, megabytes  # noqa: F401 (load_npz: pipelines and tests read it from here)

#: GRAB object-contact labels of each hand (SMPL-X part ids): palm/wrist, then fingers.
LEFT_HAND_LABELS = (21,) + tuple(range(26, 41))
RIGHT_HAND_LABELS = (22,) + tuple(range(41, 56))
HAND_LABELS = {"left": LEFT_HAND_LABELS, "right": RIGHT_HAND_LABELS}
HAND_KEYS = {"right": "rhand", "left": "lhand"}
#: GRAB's contact labels are SMPL-X part ids (0 = none, hands 21-55); anything past this is not GRAB data.
MAX_CONTACT_LABEL = 1023
#: Largest |coordinate| (metres) a hand or object translation may have. The store keeps
#: positions in float32, whose spacing is 7.6 um between 64 and 128 m (a store shifted by 90 m
#: still passes ``hoi validate``'s 10 um feature check; at 1,000 m the spacing is 61 um and it
#: fails; at 1e5 m, 7.8 mm, a hand's 778 vertices collapse onto a dozen x values). Capture
#: volumes (GRAB's mocap room, HO3D's camera frame) are a few metres across: beyond 100 m a
#: value is a unit or export error, not a hand.
MAX_COORD_M = 100.0
FLOAT32_MAX = float(np.finfo(np.float32).max)
_SEQ_NAME = re.compile(r"^[A-Za-z0-9]+_.+\.npz$")


# --------------------------------------------------------------------------- root


@dataclass(frozen=True)
class GrabRoot:
    """A located GRAB root: ``root`` holds ``grab/`` and ``tools/``."""

    root: Path
    given: Path
    found_as: str  # "root" or "root/grab"

    @property
    def grab_dir(self) -> Path:
        return self.root / "grab"

    def subjects(self) -> list[str]:
        """Subject folders ``s1..s10`` present, in numeric order."""
        subs = []
        for p in self.grab_dir.iterdir():
            if not re.fullmatch(r"s\d+", p.name):
                continue
            if p.is_dir():
                subs.append(p.name)
            elif p.is_symlink():  # a subject link that leads nowhere (or loops): never dropped silently
                raise InputError(p, None, _bad_link(p))
        return sorted(subs, key=lambda s: int(s[1:]))

    def sequences(self, subjects: list[str] | None = None) -> list[Path]:
        """Sequence files ``grab/s*/<obj>_<intent>[_k].npz``, sorted by subject then name."""
        out: list[Path] = []
        for sbj in self.subjects():
            if subjects and sbj not in subjects:
                continue
            # a sequence name that is not a readable file (a looping or dangling link) is kept:
            # reading it fails naming the file, and --skip-bad skips it, instead of the sequence
            # vanishing from the store without a word
            out += sorted(p for p in (self.grab_dir / sbj).iterdir()
                          if _SEQ_NAME.match(p.name) and (p.is_file() or p.is_symlink()))
        return out

    def resolve(self, rel: str, source: str | os.PathLike, field_name: str) -> Path:
        """A path stored in a sequence file, relative to the root; refuses escapes (``../../etc``)."""
        if not isinstance(rel, str) or not rel:
            raise InputError(source, field_name, f"expected a path relative to the GRAB root, got {rel!r}")
        if os.path.isabs(rel):
            raise InputError(source, field_name, f"absolute path {rel!r} refused: paths must be relative to the GRAB root")
        try:
            p = (self.root / rel).resolve()
            root = self.root.resolve()
        except (RuntimeError, OSError):  # Python < 3.13 raises RuntimeError on a symlink loop
            raise InputError(source, field_name, f"path {rel!r}: {_bad_link(self.root / rel)}") from None
        if p != root and root not in p.parents:
            raise InputError(source, field_name, f"path {rel!r} leaves the GRAB root: refused")
        if not p.is_file():
            raise InputError(source, field_name, f"file {rel!r} does not exist under {self.root}")
        return p


def _bad_link(p: Path) -> str:
    """Why a symbolic link cannot be followed, in words."""
    try:
        os.stat(p)
    except OSError as err:
        if err.errno == errno.ELOOP:
            return "a symbolic link loop (the link leads back to itself)"
        return f"a symbolic link to nothing ({err.strerror})"
    except RuntimeError:
        return "a symbolic link loop (the link leads back to itself)"
    return "a symbolic link that cannot be followed"


def find_grab_root(path: str | os.PathLike) -> GrabRoot:
    """Accept the GRAB root (holding ``grab/`` and ``tools/``) or ``ROOT/grab`` itself."""
    given = Path(path)
    if not given.is_dir():
        raise InputError(given, None, "GRAB root does not exist or is not a folder")
    if (given / "grab").is_dir() and (given / "tools").is_dir():
        return GrabRoot(given, given, "root")
    if given.name == "grab" and (given.parent / "tools").is_dir():
        return GrabRoot(given.parent, given, "root/grab")
    raise InputError(given, None, "not a GRAB root: expected grab/ and tools/ inside it (or the grab/ folder itself)")


# --------------------------------------------------------------------------- npz


#: The most frames a GRAB sequence file may declare: 20,000 (167 s at 120 fps). GRAB's
#: longest sequences have ~4,500 frames; ``hoi synth grab --frames`` writes up to 20,000.
MAX_FRAMES = 20_000
#: SMPL-X body vertices (``contact.body`` is ``(T, 10475)``).
N_BODY_VERTS = 10_475
#: The most vertices a contact mesh may have (``contact.object`` is ``(T, V_obj)``):
#: GRAB's contact meshes have up to ~50k.
MAX_OBJECT_VERTS = 65_536
#: Bytes per frame a GRAB member may hold: ``contact`` the body's and the object's labels at
#: up to 8 bytes each (GRAB writes int8: 8x headroom); every other member 4 KiB (``body``'s
#: 301 parameters per frame take 2.4 KiB in float64).
GRAB_BYTES_PER_FRAME = {"contact": 8 * (N_BODY_VERTS + MAX_OBJECT_VERTS)}
GRAB_OTHER_BYTES_PER_FRAME = 4096
#: Bytes any member may hold besides its frames: .npy header, pickle framing, paths, scalars.
GRAB_FIXED_BYTES = 1 << 20


def _grab_member_bytes(key: str, read: dict) -> tuple[int, str]:
    """GRAB's bound on member ``key``: scaled by the file's own ``n_frames`` (read first)."""
    if key == "n_frames":
        return GRAB_FIXED_BYTES, "a frame count holds"
    if "n_frames" not in read:
        raise InputError(None, "n_frames", "missing")
    n = _number(read["n_frames"], None, "n_frames", int)
    if n <= 0:
        raise InputError(None, "n_frames", f"the sequence has {n} frames")
    if n > MAX_FRAMES:
        raise InputError(None, "n_frames", f"{n:,} frames: more than a GRAB sequence holds (at most {MAX_FRAMES:,})")
    per = GRAB_BYTES_PER_FRAME.get(key, GRAB_OTHER_BYTES_PER_FRAME)
    limit = GRAB_FIXED_BYTES + n * per
    return limit, f"a GRAB sequence of {n:,} frames (n_frames) holds at most {megabytes(limit)} in it"


#: The bounds :func:`read_grab_sequence` reads a GRAB sequence file with.
GRAB_LIMITS = NpzLimits(member_bytes=_grab_member_bytes, first=("n_frames",), max_members=64)


def _get(d: Any, dotted: str, src: str) -> Any:
    cur = d
    walked = []
    for part in dotted.split("."):
        walked.append(part)
        if not isinstance(cur, dict) or part not in cur:
            raise InputError(src, ".".join(walked), "missing")
        cur = cur[part]
    return cur


def check_range(arr: np.ndarray, src: str, field_name: str, max_abs: float | None = None,
                unit: str = "m", frames: bool = True) -> None:
    """Values float32 cannot hold (the store's float32 arrays would read inf), and with
    ``max_abs`` values beyond it (:data:`MAX_COORD_M`), are an :class:`InputError` naming the
    first frame; ``arr`` is finite, frames along axis 0 (vectorised: one pass)."""
    if not arr.size:
        return
    mag = np.abs(arr.reshape(arr.shape[0], -1) if arr.ndim else arr.reshape(1, 1)).max(axis=1)
    checks = [(FLOAT32_MAX, "beyond float32's range (the store keeps float32: it would read inf)")]
    if max_abs is not None:
        checks.append((max_abs, f"beyond {max_abs:g} {unit}, absurd for a hand or an object (hoidata.grab."
                                "MAX_COORD_M; float32 keeps too few digits there)"))
    for bound, why in checks:
        over = np.flatnonzero(mag > bound)
        if len(over):
            f = int(over[0])
            at = f" at frame {f}" if frames else ""
            raise InputError(src, field_name, f"{float(mag[f]):.3g}{at} is {why}")


def _array(d: Any, dotted: str, src: str, shape: tuple, finite: bool = True,
           max_abs: float | None = None) -> np.ndarray:
    """Fetch ``dotted`` as a float64 array of ``shape`` (-1 = any length); finite values must fit
    float32 and, with ``max_abs``, lie within it (:func:`check_range`)."""
    value = _get(d, dotted, src)
    try:
        arr = np.asarray(value)
    except Exception:
        raise InputError(src, dotted, f"not an array ({type(value).__name__})") from None
    if arr.dtype.kind not in "biuf":
        raise InputError(src, dotted, f"expected numbers, got dtype {arr.dtype}")
    if arr.ndim != len(shape) or any(s != -1 and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("T" if s == -1 else str(s) for s in shape) + ")"
        raise InputError(src, dotted, f"expected shape {want}, got {tuple(arr.shape)}")
    arr = arr.astype(np.float64, copy=False)
    if finite and not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero((~np.isfinite(arr.reshape(arr.shape[0], -1))).any(axis=1))[0]) if arr.ndim else 0
        raise InputError(src, dotted, f"holds NaN or inf (first at frame {bad})")
    if finite:
        check_range(arr, src, dotted, max_abs)
    return arr


@dataclass
class GrabHand:
    """One hand's MANO parameters as read (float64) and its subject template path."""

    global_orient: np.ndarray  # (T, 3) axis-angle, rad
    hand_pose: np.ndarray      # (T, 24) PCA coefficients
    transl: np.ndarray         # (T, 3) m
    vtemp: Path                # subject hand mesh (.ply)


@dataclass
class GrabSequence:
    """What the pipeline needs from one GRAB sequence file.

    ``touches[hand]`` (ceil(T/step),) bool: that hand touches the object in kept source
    frame ``k*step`` (from the object contact labels), computed at read time so the
    large ``contact.object`` array is not kept.
    """

    path: Path
    name: str            # "s1/mug_drink_1"
    subject: str
    gender: str
    object_name: str
    intent: str
    framerate: float
    n_frames: int
    object_mesh: Path
    object_rotvec: np.ndarray   # (T, 3)
    object_transl: np.ndarray   # (T, 3)
    hands: dict[str, GrabHand] = field(default_factory=dict)
    touches: dict[str, np.ndarray] = field(default_factory=dict)  # hand -> (ceil(T/step),) touches the object
    step: int = 1

    def other_touch(self, hand: str) -> np.ndarray:
        other = "left" if hand == "right" else "right"
        return self.touches[other]


def _number(value: Any, src: str, key: str, kind: type):
    """A scalar field as ``kind`` (int or float), or an InputError naming it."""
    try:
        arr = np.asarray(value)
        if arr.shape != () or arr.dtype.kind not in "biuf":
            raise TypeError
        return kind(arr)
    except (TypeError, ValueError, OverflowError):
        raise InputError(src, key, f"expected a number, got {type(value).__name__} {str(value)[:40]!r}") from None


def _str(d: dict, key: str, src: str) -> str:
    value = _get(d, key, src)
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value.item()
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if not isinstance(value, str):
        raise InputError(src, key, f"expected a string, got {type(value).__name__}")
    return value


def read_grab_sequence(path: str | os.PathLike, root: GrabRoot, hands: tuple[str, ...] = ("right", "left"),
                       n_comps: int = 24, step: int = 1) -> GrabSequence:
    """Read and check one GRAB sequence file.

    ``touches`` are computed only on the kept source frames ``0, step, 2*step, ...``
    (reading the large contact array once).

    Returns parameters as float64 arrays; raises :class:`InputError` (file + field)
    for a missing key, a wrong shape, NaN/inf, zero frames or a bad mesh path.
    """
    path = Path(path)
    src = str(path)
    d = load_npz(path, GRAB_LIMITS)
    rel = path.relative_to(root.grab_dir) if root.grab_dir in path.parents else Path(path.parent.name) / path.name
    name = str(rel.with_suffix("")).replace(os.sep, "/")
    obj_name = path.name.split("_", 1)[0]
    n_frames = _number(_get(d, "n_frames", src), src, "n_frames", int)
    if n_frames <= 0:
        raise InputError(src, "n_frames", f"the sequence has {n_frames} frames")
    framerate = _number(_get(d, "framerate", src), src, "framerate", float)
    if not np.isfinite(framerate) or framerate <= 0:
        raise InputError(src, "framerate", f"expected a positive frame rate, got {framerate}")
    comps = _number(d.get("n_comps", n_comps), src, "n_comps", int)
    if comps != n_comps:
        raise InputError(src, "n_comps", f"expected {n_comps} PCA components, got {comps}")
    T = n_frames
    seq = GrabSequence(
        path=path, name=name, subject=_str(d, "sbj_id", src), gender=_str(d, "gender", src),
        object_name=obj_name, intent=_str(d, "motion_intent", src), framerate=framerate, n_frames=T,
        object_mesh=root.resolve(_str(d, "object.object_mesh", src), src, "object.object_mesh"),
        object_rotvec=_array(d, "object.params.global_orient", src, (T, 3)),
        object_transl=_array(d, "object.params.transl", src, (T, 3), max_abs=MAX_COORD_M),
    )
    file_obj = _str(d, "obj_name", src)
    if file_obj != obj_name:
        raise InputError(src, "obj_name", f"{file_obj!r} does not match the file name's object {obj_name!r}")
    for hand in hands:
        key = HAND_KEYS[hand]
        seq.hands[hand] = GrabHand(
            global_orient=_array(d, f"{key}.params.global_orient", src, (T, 3)),
            hand_pose=_array(d, f"{key}.params.hand_pose", src, (T, n_comps)),
            transl=_array(d, f"{key}.params.transl", src, (T, 3), max_abs=MAX_COORD_M),
            vtemp=root.resolve(_str(d, f"{key}.vtemp", src), src, f"{key}.vtemp"),
        )
    contact = _get(d, "contact.object", src)
    try:
        contact = np.asarray(contact)
    except Exception:  # ragged lists
        raise InputError(src, "contact.object", f"not an array ({type(contact).__name__})") from None
    if contact.ndim != 2 or contact.shape[0] != T or contact.dtype.kind not in "biuf":
        raise InputError(src, "contact.object", f"expected integer labels of shape (T={T}, V_obj), "
                                                f"got {contact.dtype} {tuple(contact.shape)}")
    if contact.dtype.kind == "f" and contact.size and not np.all(np.isfinite(contact[::step])):
        raise InputError(src, "contact.object", "holds NaN or inf (expected integer labels)")
    seq.touches, lo, hi = scan_contact(contact, step)
    if lo is not None and (lo < 0 or hi > MAX_CONTACT_LABEL):
        raise InputError(src, "contact.object", f"labels outside 0..{MAX_CONTACT_LABEL} (min {lo}, max {hi}): "
                                                "not GRAB contact labels")
    seq.step = step
    return seq


_HAND_BITS = {"left": 1, "right": 2}


def _hand_lut() -> np.ndarray:
    """label -> the hand bits (:data:`_HAND_BITS`) of the hands it is a part of."""
    lut = np.zeros(max(HAND_LABELS["right"] + HAND_LABELS["left"]) + 1, dtype=np.uint8)
    for hand, ids in HAND_LABELS.items():
        lut[np.asarray(ids)] |= _HAND_BITS[hand]
    return lut


def touch_masks(contact: np.ndarray) -> dict[str, np.ndarray]:
    """Per frame, does each hand touch the object? ``contact (T, V_obj)`` int labels -> hand -> (T,) bool.

    One pass over the (large) array in a compiled loop (numba): per frame, the OR of a
    lookup table's hand bits over its non-zero labels (most labels are 0, no contact).
    """
    return scan_contact(contact, 1)[0]


def scan_contact(contact: np.ndarray, step: int = 1) -> tuple[dict[str, np.ndarray], Any, Any]:
    """:func:`touch_masks` of the frames ``0, step, 2*step, ...`` of ``contact (T, V_obj)``, and
    the smallest and largest label among them (None, None when there are none).

    GRAB's labels are one byte per vertex (60-200 MB per file, nearly all 0): those are
    read 8 at a time and a word of zeros is skipped whole, one pass for masks and range
    (the range is that of ``min``/``max``, the masks those of the per-label loop; tested).
    """
    labels = np.asarray(contact)
    kept = labels[::step]
    if not kept.size:
        return {hand: np.zeros(kept.shape[0], bool) for hand in HAND_LABELS}, None, None
    lut = _hand_lut()
    if labels.ndim == 2 and labels.dtype.kind in "iu" and labels.dtype.itemsize == 1 and labels.flags.c_contiguous:
        flat = labels.reshape(-1)
        words = flat[: flat.size // 8 * 8].view(np.uint64)
        per_frame, lo, hi = _scan_kernel()(flat, words, labels.shape[1], step, kept.shape[0], lut)
        lo, hi = labels.dtype.type(lo), labels.dtype.type(hi)
    else:
        lo, hi = kept.min(), kept.max()
        per_frame = _touch_kernel()(kept.astype(np.int64) if kept.dtype.kind == "f" else kept, lut)
    return {hand: (per_frame & bit) > 0 for hand, bit in _HAND_BITS.items()}, lo, hi


_TOUCH = None


def _compile_touch():
    from numba import njit

    @njit(cache=True, nogil=True)
    def frame_bits(labels, lut):  # pragma: no cover - compiled
        n = lut.shape[0]
        out = np.zeros(labels.shape[0], np.uint8)
        for t in range(labels.shape[0]):
            b = 0
            for j in range(labels.shape[1]):
                v = labels[t, j]
                if v != 0 and 0 <= v < n:  # labels past the table (body parts) are no hand
                    b |= lut[v]
            out[t] = b
        return out

    @njit(cache=True, nogil=True)
    def scan_bytes(flat, words, row, step, n_rows, lut):  # pragma: no cover - compiled
        # rows 0, step, ... of the (T, row) labels ``flat``; ``words``: its bytes 8 at a time
        n = lut.shape[0]
        out = np.zeros(n_rows, np.uint8)
        lo, hi, zero = 1 << 30, -(1 << 30), False
        for k in range(n_rows):
            a = k * step * row
            b = a + row
            bits = 0
            i = a
            while i < b:
                if i % 8 == 0 and i + 8 <= b and words[i // 8] == 0:
                    zero = True
                    i += 8
                    continue
                v = np.int64(flat[i])
                if v == 0:
                    zero = True
                else:
                    lo = min(lo, v)
                    hi = max(hi, v)
                    if 0 <= v < n:  # labels past the table (body parts) are no hand
                        bits |= lut[v]
                i += 1
            out[k] = bits
        if zero:
            lo, hi = min(lo, 0), max(hi, 0)
        return out, lo, hi

    return frame_bits, scan_bytes


def _touch_kernel():
    """The compiled per-label loop of :func:`scan_contact` (built on first use; numba caches it on disk)."""
    global _TOUCH
    if _TOUCH is None:
        _TOUCH = _compile_touch()
    return _TOUCH[0]


def _scan_kernel():
    """The compiled 8-labels-at-a-time loop of :func:`scan_contact`."""
    _touch_kernel()
    return _TOUCH[1]


# --------------------------------------------------------------------------- meshes


def load_mesh(path: str | os.PathLike, source: str | os.PathLike | None = None, field_name: str = "mesh"):
    """Load a mesh file with vertex order kept (``process=False``); InputError if it is not a mesh."""
    import trimesh

    src = os.fspath(source) if source else os.fspath(path)
    try:
        mesh = trimesh.load(os.fspath(path), process=False, force="mesh")
    except Exception as err:
        raise InputError(os.fspath(path), field_name, f"not a readable mesh ({type(err).__name__}: {err})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise InputError(os.fspath(path), field_name, "not a triangle mesh (no vertices or faces)")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputError(os.fspath(path), field_name, "vertices hold NaN or inf")
    from .objects import check_mesh

    # faces inside the vertices, coordinates a float32 store holds, a surface to sample
    check_mesh(mesh.vertices, mesh.faces, os.fspath(path), field_name)
    del src
    return mesh


def load_hand_template(path: str | os.PathLike, source: str | os.PathLike, field_name: str) -> np.ndarray:
    """A GRAB subject hand mesh as a MANO ``v_template``: (778, 3) float64, metres."""
    mesh = load_mesh(path, source, field_name)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if v.shape != (778, 3):
        raise InputError(os.fspath(path), field_name, f"expected a MANO hand mesh with 778 vertices, got {len(v)}")
    return v
