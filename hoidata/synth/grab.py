"""A synthetic dataset in GRAB's real on-disk layout (GRAB itself is licensed, never shipped).

:func:`write_grab_root` writes, under ``out``::

    grab/s1..sN/<obj>_<intent>_<k>.npz             one sequence each (GRAB's keys, see below)
    tools/object_meshes/contact_meshes/<obj>.ply   every object used, plus table.ply
    tools/subject_meshes/<gender>/<sbj>.ply        body template (10,475 vertices; path only)
    tools/subject_meshes/<gender>/<sbj>_rhand.ply  subject's right / left hand template
    tools/subject_meshes/<gender>/<sbj>_lhand.ply  (778 vertices, the model's faces)
    mano/MANO_RIGHT.pkl, mano/MANO_LEFT.pkl        the synthetic hand model, official pickle layout
    hoi-synth-grab.txt                             this generator's mark: it may rewrite such a root

Sequence files are written like GRAB's (``np.savez_compressed(path, **data)``: every
top-level value through ``np.asanyarray``, so the nested dicts are 0-d object arrays and the
strings 0-d unicode arrays; ``np.load(f, allow_pickle=True)[key].item()`` works on every key),
but with a fixed zip timestamp so the same seed gives byte-identical files.

Keys: ``gender``, ``sbj_id``, ``obj_name``, ``motion_intent``, ``framerate`` (120.0),
``n_frames``, ``n_comps`` (24), ``body``, ``lhand``, ``rhand`` (``{params, vtemp}``), ``object``
(``{params, object_mesh}``), ``table`` (``{params, table_mesh}``), ``contact`` (``{body (T, 10475),
object (T, V_obj)}``, int8 labels, 0 = none). All params float64.

Geometry and conventions (GRAB's):

* world z up, metres, 120 fps. Table top at a seeded height in [0.72, 0.78] m
  (``table.params.transl[:, 2]``; ``table.ply`` has its top face at local z = 0).
* object pose, row vectors: ``world = local @ R(object.params.global_orient) + transl``.
* hands: smplx MANO with ``v_template`` = the subject's hand mesh, 24 PCA components,
  ``flat_hand_mean=True``, betas 0; ``fullpose == hand_pose @ hands_components[:24]``.
  ``verts = R(global_orient) (v_rest - J0) + J0 + transl`` with J0 the wrist joint of the
  subject's rest hand.
* contact labels on object vertices: right hand 22 (palm) and 41-55 (index1..3, middle1..3,
  pinky1..3, ring1..3, thumb1..3: 40 + MANO joint id), left hand 21 and 26-40 (25 + joint id),
  from the part (skinning-weight argmax) of the nearest hand vertex within 5 mm.
  ``contact.body`` marks a fixed block of body vertex ids per label present in that frame
  (shape, dtype and ids only; the body is not simulated).

The motion of a sequence is :mod:`hoidata.synth.grab_motion`'s.
"""

from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..grab import LEFT_HAND_LABELS, N_BODY_VERTS, RIGHT_HAND_LABELS
from ..mano import FILE_NAMES
from ..splits import GRAB_TEST_OBJECTS, GRAB_VAL_OBJECTS, grab_split_of
from . import objects as O
from .files import write_npz, write_ply
from .grab_motion import (Hand, ObjectMesh, Scene, Spec, active_hand, holding_hand, make_scene, noise,
                          object_motion, other_hand_grasp, resting_hand, search_grasp)
from .grasp import CONTACT_RADIUS, N_COMPS, HandKit
from .hand_model import build_hand_arrays
from .mano_file import write_mano_pkl
from .motion import rz
from .primitives import revolve_exact

FPS = 120.0
N_SURFACE_SAMPLES = 20000
#: Written at the root: a folder holding it may be rewritten (stale sequences are removed).
MARKER = "hoi-synth-grab.txt"

GENERIC_INTENTS = ("lift", "pass", "offhand", "inspect")
#: GRAB's object-specific intents (besides the generic ones).
INTENTS: dict[str, tuple[str, ...]] = {
    "mug": ("drink", "toast"), "cup": ("drink", "pour"), "wineglass": ("drink", "toast"),
    "waterbottle": ("drink", "pour", "shake"), "apple": ("eat",), "banana": ("eat", "peel"),
    "binoculars": ("see",), "camera": ("takepicture", "browse"), "toothpaste": ("squeeze", "screw"),
    "toothbrush": ("brush",), "fryingpan": ("cook",), "knife": ("chop", "peel"), "phone": ("call",),
    "hammer": ("use",), "flashlight": ("on",), "stapler": ("staple",), "teapot": ("pour",),
    "flute": ("play",), "gamecontroller": ("play",), "eyeglasses": ("wear", "clean"),
    "headphones": ("use",), "mouse": ("use",), "scissors": ("use",), "lightbulb": ("screw",),
    "stamp": ("stamp",), "alarmclock": ("see",), "watch": ("set",), "airplane": ("fly",),
    "train": ("play",), "doorknob": ("use",), "piggybank": ("use",), "elephant": ("play",),
    "hand": ("shake",),
}
_SPLIT_PATTERN = ("train", "test", "val", "train", "test", "train")
_POOLS = {"train": tuple(n for n in O.OBJECT_NAMES if grab_split_of(n) == "train"), "test": GRAB_TEST_OBJECTS,
          "val": GRAB_VAL_OBJECTS}


def body_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A closed humanoid surface of revolution with exactly 10,475 vertices (SMPL-X's count),
    y up like SMPL-X's template, pelvis near the origin."""
    z = np.array([0.0, 0.02, 0.1, 0.45, 0.8, 0.92, 1.05, 1.25, 1.40, 1.46, 1.50, 1.54, 1.60, 1.68, 1.72, 1.74])
    r = np.array([0.0, 0.13, 0.12, 0.13, 0.17, 0.18, 0.14, 0.17, 0.20, 0.13, 0.06, 0.06, 0.095, 0.09, 0.05, 0.0])
    zz = np.linspace(0.0, 1.74, 102)
    prof = np.stack([np.interp(zz, z, r), zz], axis=1)
    prof[0, 0] = prof[-1, 0] = 0.0
    counts = np.full(100, (N_BODY_VERTS - 2) // 100)
    counts[: N_BODY_VERTS - 2 - counts.sum()] += 1
    v, f = revolve_exact(prof, counts)
    return np.stack([v[:, 0], v[:, 2] - 0.92, -v[:, 1]], axis=1), f  # z-up -> y-up


def _gender(subject: int) -> str:
    """Odd subjects male, even female (so both subject_meshes folders exist)."""
    return "male" if subject % 2 == 1 else "female"


def _schedule(subjects: int, per_subject: int, frames: int, seed: int, full_size: bool) -> list[Spec]:
    """Each sequence's subject, object, intent, active hand, bimanual flag and length."""
    rng = np.random.default_rng([int(seed), 101])
    specs: list[Spec] = []
    for s in range(1, subjects + 1):
        counts: dict[tuple[str, str], int] = {}
        for _ in range(per_subject):
            g = len(specs)
            pool = _POOLS[_SPLIT_PATTERN[g % len(_SPLIT_PATTERN)]]
            obj = pool[int(rng.integers(len(pool)))]
            intents = INTENTS.get(obj, ()) + GENERIC_INTENTS
            intent = intents[int(rng.integers(len(intents)))]
            k = counts[(obj, intent)] = counts.get((obj, intent), 0) + 1
            n = int(rng.integers(491, 4461)) if full_size else int(frames)
            specs.append(Spec(subject=s, gender=_gender(s), obj=obj, intent=intent, k=k,
                              hand="left" if g % 4 == 3 else "right",
                              bimanual=intent in ("pass", "offhand") or g % 4 == 1, frames=n, index=g))
    return specs


def _make_sequence(spec: Spec, kits: dict[str, HandKit], subj: dict, seed: int, mesh: ObjectMesh
                   ) -> tuple[dict[str, Any], dict[str, Any]]:
    """One sequence's GRAB dict and what the generator knows about it (its summary entry)."""
    sc = make_scene(spec, seed, mesh)
    side = spec.hand
    other = "left" if side == "right" else "right"
    hf = kits[side].frame(spec.sbj, subj[side])
    grasp = search_grasp(sc, hf)
    Rd, od = object_motion(sc)
    # object pose (column convention): R_o = Rd R0, t_o = t0 + od
    R_o = np.einsum("nij,jk->nik", Rd, sc.R0)
    t_o = sc.t0 + od
    track, gap0 = active_hand(sc, hf, grasp, Rd, od)
    active = Hand(kits[side], hf, track)
    of = kits[other].frame(spec.sbj, subj[other])
    passive = resting_hand(sc, of)
    touch = None
    if spec.bimanual:
        touch = other_hand_grasp(sc, of, active, R_o, t_o)
        if touch is not None:
            passive = holding_hand(sc, of, passive, touch, R_o, t_o)
    hands = {side: active, other: Hand(kits[other], of, passive)}
    contact_obj, present = _contacts(hands, R_o, t_o, sc.mesh.vertices)
    info = {
        "name": f"{spec.sbj}/{spec.name}", "hand": side, "bimanual": touch is not None,
        "frames": spec.frames, "grasp": [int(sc.at["hold"]), int(sc.at["release"])], "start_gap": float(gap0),
        "touch": [int(touch.start), int(touch.end)] if touch is not None else None,
        "touch_window": ([int(touch.start - touch.transition), int(touch.end + touch.transition)]
                         if touch is not None else None),
        "closure": float(hf.closures[grasp.closure_index]),
        "digit_closures": [float(c) for c in hf.closures[grasp.digit_index]],
        "gap": float(grasp.gap), "mode": grasp.mode,
        "table_z": sc.table_z,
    }
    return _pack(sc, hands, R_o, t_o, contact_obj, present), info


def _contacts(hands: dict[str, Hand], R_o: np.ndarray, t_o: np.ndarray, mverts: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Object contact labels (T, V_obj) int8 and the labels present per frame (T, 56) bool.

    Each hand's vertices are expressed in the object frame; frames with the same relative
    configuration (the whole hold) are computed once. An object vertex takes the label of the
    nearest hand vertex within 5 mm; where both hands reach a vertex the active hand (first
    in ``hands``) keeps it.
    """
    T = len(R_o)
    labels = np.zeros((T, len(mverts)), np.int8)
    present = np.zeros((T, 56), bool)
    tree = cKDTree(mverts)
    centre = (mverts.max(0) + mverts.min(0)) / 2
    r_obj = float(np.linalg.norm(mverts - centre, axis=1).max())
    for kit, hf, (R_h, P_h, pose) in hands.values():
        R_loc = np.einsum("nji,njk->nik", R_o, R_h)
        P_loc = np.einsum("nji,nj->ni", R_o, P_h - t_o)
        pc = np.einsum("nij,j->ni", R_loc, hf.palm_centre) + P_loc
        cand = np.flatnonzero(np.linalg.norm(pc - centre, axis=1) < r_obj + hf.radius + CONTACT_RADIUS)
        if len(cand) == 0:
            continue
        key = np.round(np.concatenate([R_loc[cand].reshape(len(cand), 9), P_loc[cand], pose[cand]], axis=1), 9)
        _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inv = inv.ravel()
        uc = cand[first]
        go = Rotation.from_matrix(R_loc[uc]).as_rotvec()
        flat = kit.forward(go, pose[uc], kit.transl(R_loc[uc], P_loc[uc], hf.J0), hf.template).reshape(-1, 3)
        dist, _ = tree.query(flat, k=1, distance_upper_bound=CONTACT_RADIUS)
        near = np.flatnonzero(np.isfinite(dist))
        if len(near) == 0:
            continue
        pairs = tree.sparse_distance_matrix(cKDTree(flat[near]), CONTACT_RADIUS, output_type="ndarray")
        oi = pairs["i"].astype(np.int64)
        hj = near[pairs["j"]]
        u, hv = hj // 778, hj % 778  # configuration, hand vertex
        order = np.lexsort((hv, pairs["v"], oi, u))  # per (u, object vertex): nearest hand vertex first
        u, oi, hv = u[order], oi[order], hv[order]
        keep = np.ones(len(u), bool)
        keep[1:] = (u[1:] != u[:-1]) | (oi[1:] != oi[:-1])
        u, oi, lab = u[keep], oi[keep], kit.vertex_label[hv[keep]]
        # group the (u, vertex, label) triples by configuration and write each to its frames
        bounds = np.flatnonzero(np.r_[True, u[1:] != u[:-1], True])
        frames_of = np.argsort(inv, kind="stable")
        fb = np.searchsorted(inv[frames_of], np.arange(len(uc) + 1))
        for b0, b1 in zip(bounds[:-1], bounds[1:]):
            rows = cand[frames_of[fb[u[b0]]:fb[u[b0] + 1]]]
            cols = oi[b0:b1]
            block = labels[np.ix_(rows, cols)]
            labels[np.ix_(rows, cols)] = np.where(block == 0, lab[b0:b1][None, :], block)
            present[np.ix_(rows, np.unique(lab[b0:b1]))] = True
    return labels, present


def _pack(sc: Scene, hands: dict[str, Hand], R_o: np.ndarray, t_o: np.ndarray, contact_obj: np.ndarray,
          present: np.ndarray) -> dict:
    """The sequence's GRAB dict (module docstring): hand and body parameters, object and
    table poses, contact labels (``present`` (T, 56): the labels touching per frame)."""
    spec, rng, T = sc.spec, sc.rng, len(sc.t)
    contact_body = np.zeros((T, N_BODY_VERTS), np.int8)
    for base, labels in ((7400, RIGHT_HAND_LABELS), (4600, LEFT_HAND_LABELS)):
        for k, lab in enumerate(labels):  # a fixed block of body vertex ids per label
            rows = np.flatnonzero(present[:, lab])
            if len(rows):
                contact_body[np.ix_(rows, base + 20 * k + np.arange(12))] = lab
    hand = {}
    for side in ("right", "left"):
        kit, hf, (R_h, P_h, pose) = hands[side]
        hand[side] = {"global_orient": Rotation.from_matrix(R_h).as_rotvec(), "hand_pose": np.asarray(pose, np.float64),
                      "transl": kit.transl(R_h, P_h, hf.J0),
                      "fullpose": pose @ kit.components}
    # body: standing behind the table edge, facing +y (SMPL-X is y-up, facing +z); only shapes
    # matter for the body: a constant pose per sequence keeps the files small
    R_body = rz(math.pi) @ Rotation.from_rotvec([math.pi / 2, 0, 0]).as_matrix()
    body = {"transl": np.array([0.0, -0.62, 0.93]) + noise(rng, T, 3, 0.01, 30),
            "global_orient": np.tile(Rotation.from_matrix(R_body).as_rotvec(), (T, 1)),
            "body_pose": np.tile(rng.normal(0, 0.1, 63), (T, 1)),
            # separate arrays: equal ones would be pickled as one object, changing the bytes
            "jaw_pose": np.zeros((T, 3)), "leye_pose": np.zeros((T, 3)), "reye_pose": np.zeros((T, 3)),
            "left_hand_pose": hand["left"]["hand_pose"].copy(), "right_hand_pose": hand["right"]["hand_pose"].copy()}
    body["fullpose"] = np.concatenate([body[k] for k in ("global_orient", "body_pose", "jaw_pose", "leye_pose",
                                                          "reye_pose")] + [hand["left"]["fullpose"],
                                                                           hand["right"]["fullpose"]], axis=1)
    body["expression"] = np.tile(rng.normal(0, 0.5, 10), (T, 1))
    tmpl = f"tools/subject_meshes/{spec.gender}/{spec.sbj}"
    meshes = "tools/object_meshes/contact_meshes"
    go_obj = Rotation.from_matrix(np.transpose(R_o, (0, 2, 1))).as_rotvec()  # GRAB: world = local @ R + t
    return {
        "gender": spec.gender, "sbj_id": spec.sbj, "obj_name": spec.obj, "motion_intent": spec.intent,
        "framerate": FPS, "n_frames": T, "n_comps": N_COMPS,
        "body": {"params": body, "vtemp": f"{tmpl}.ply"},
        "lhand": {"params": hand["left"], "vtemp": f"{tmpl}_lhand.ply"},
        "rhand": {"params": hand["right"], "vtemp": f"{tmpl}_rhand.ply"},
        "object": {"params": {"global_orient": go_obj, "transl": np.asarray(t_o, np.float64)},
                   "object_mesh": f"{meshes}/{spec.obj}.ply"},
        "table": {"params": {"global_orient": np.zeros((T, 3)), "transl": np.tile([0.0, 0.0, sc.table_z], (T, 1))},
                  "table_mesh": f"{meshes}/table.ply"},
        "contact": {"body": contact_body, "object": contact_obj},
    }


def _write_objects(mesh_dir: Path, names: list[str], full_size: bool) -> dict[str, ObjectMesh]:
    """Write each object's contact mesh and ``table.ply``; return the objects with their surface
    samples and bounding radius."""
    meshes = {}
    for name in names:
        m = O.object_mesh(name, full_size)
        v = np.asarray(m.vertices)
        write_ply(mesh_dir / f"{name}.ply", v, m.faces)
        ctr = (v.max(0) + v.min(0)) / 2
        meshes[name] = ObjectMesh(v, *O.surface_samples(name, N_SURFACE_SAMPLES, full_size),
                                  float(np.linalg.norm(v - ctr, axis=1).max()))
    tm = O.table_mesh()
    write_ply(mesh_dir / "table.ply", tm.vertices, tm.faces)
    return meshes


def _write_subjects(folder: Path, kits: dict[str, HandKit], subjects: int, seed: int) -> dict[int, dict]:
    """Write each subject's hand templates (seeded shape, the model's faces) and body mesh under
    ``folder/<gender>/``; return subject -> side -> template (778, 3)."""
    bv, bf = body_mesh()
    templates = {}
    for s in range(1, subjects + 1):
        rng = np.random.default_rng([seed, 303, s])
        betas = np.clip(rng.normal(0, 1.0, 10), -2.5, 2.5)
        templates[s] = {side: kits[side].template_for(betas) for side in ("right", "left")}
        for side, suffix in (("right", "rhand"), ("left", "lhand")):
            write_ply(folder / _gender(s) / f"s{s}_{suffix}.ply", templates[s][side], kits[side].faces)
        write_ply(folder / _gender(s) / f"s{s}.ply", bv * (1.0 + 0.04 * float(rng.standard_normal())), bf)
    return templates


@contextlib.contextmanager
def _torch_threads(n: int):
    """Run MANO on a fixed thread count (bit-reproducible floats), restoring the setting."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def write_grab_root(out: str | os.PathLike, *, subjects: int = 2, sequences_per_subject: int = 6,
                    frames: int = 480, seed: int = 0, full_size: bool = False,
                    progress: Callable[[int, int], None] | None = None) -> dict:
    """Write a synthetic GRAB root at `out`; return a summary dict (paths, counts, seed).

    Parameters
    ----------
    out : folder to write (created; files of the same names are replaced).
    subjects, sequences_per_subject : dataset size. With ``full_size`` and both left at their
        defaults (2, 6), 10 subjects x 5 sequences are written (>= 100k source frames).
    frames : frames per sequence (120 fps); ignored with ``full_size`` (seeded lengths of
        491-4,460 frames, GRAB's range).
    seed : everything is a function of it: the same seed gives byte-identical files.
    full_size : GRAB's real proportions (contact meshes ~30k vertices, long sequences); for
        benchmarks. One sequence is held in memory at a time.
    progress : called as ``progress(done, total)`` after each sequence.

    Returns a JSON-able dict: ``root``, ``seed``, ``full_size``, ``n_subjects``, ``n_sequences``,
    ``n_frames`` (source frames), ``bytes``, ``mano_dir``, ``sequences`` (per-sequence info:
    name, path, object, intent, split, hand, bimanual, frames, grasp/touch frame ranges...),
    ``objects``, ``splits`` (split -> sequence names) and ``subjects`` (id -> gender).
    """
    out = Path(out)
    seed, full_size = int(seed), bool(full_size)
    if full_size and (subjects, sequences_per_subject) == (2, 6):
        subjects, sequences_per_subject = 10, 5
    if subjects < 1 or sequences_per_subject < 1:
        raise ValueError("need at least one subject and one sequence per subject")
    if not full_size and frames < 120:
        raise ValueError(f"frames must be >= 120 (got {frames})")
    specs = _schedule(subjects, sequences_per_subject, frames, seed, full_size)
    total = sum(s.frames for s in specs)
    if full_size and (subjects, sequences_per_subject) == (10, 5) and total < 100_000:
        for s in specs:
            s.frames = min(4460, int(math.ceil(s.frames * 100_000 / total)) + 1)

    existing = sorted((out / "grab").glob("s*/*.npz")) if (out / "grab").is_dir() else []
    if existing and not (out / MARKER).is_file():
        raise FileExistsError(f"{out / 'grab'} already holds sequence files that this generator did not write; "
                              "choose an empty folder (a real GRAB root is never overwritten)")
    mesh_dir = out / "tools/object_meshes/contact_meshes"
    for sub in ("grab", "mano", "tools/object_meshes/contact_meshes", "tools/subject_meshes/male",
                "tools/subject_meshes/female"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by hoidata.synth.grab.write_grab_root (synthetic GRAB layout)\n")
    mano_dir = out / "mano"
    for side in ("right", "left"):
        write_mano_pkl(build_hand_arrays(side, seed), mano_dir / FILE_NAMES[side], seed=seed)

    objects_used = sorted({s.obj for s in specs})
    meshes = _write_objects(mesh_dir, objects_used, full_size)
    seq_infos = []
    with _torch_threads(1):
        kits = {side: HandKit(side, mano_dir) for side in ("right", "left")}
        subj_templates = _write_subjects(out / "tools/subject_meshes", kits, subjects, seed)
        for i, spec in enumerate(specs):
            data, info = _make_sequence(spec, kits, subj_templates[spec.subject], seed, meshes[spec.obj])
            path = out / "grab" / spec.sbj / f"{spec.name}.npz"
            path.parent.mkdir(parents=True, exist_ok=True)
            write_npz(path, data)
            del data  # one sequence in memory at a time
            info.update(path=str(path.relative_to(out)), object=spec.obj, intent=spec.intent,
                        subject=spec.sbj, gender=spec.gender, split=grab_split_of(spec.obj))
            seq_infos.append(info)
            if progress is not None:
                progress(i + 1, len(specs))

    # a rewritten folder keeps only this run's sequences
    written = {out / s["path"] for s in seq_infos}
    for stale in existing:
        if stale not in written:
            stale.unlink()
    for folder in (out / "grab").iterdir():
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()

    return {
        "root": str(out), "seed": seed, "full_size": full_size, "n_subjects": subjects,
        "n_sequences": len(seq_infos), "n_frames": int(sum(s["frames"] for s in seq_infos)),
        "bytes": int(sum(p.stat().st_size for p in out.rglob("*") if p.is_file())), "mano_dir": str(mano_dir),
        "sequences": seq_infos, "objects": objects_used,
        "splits": {k: [s["name"] for s in seq_infos if s["split"] == k] for k in ("train", "val", "test")},
        "subjects": {f"s{s}": _gender(s) for s in range(1, subjects + 1)},
    }
