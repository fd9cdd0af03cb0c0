"""`hoi`: the command line. Thin: parse options, call a pipeline, print, exit.

Every command wraps one importable function in ``pipelines/``. Errors in the
input (``HoiError``) print one line on stderr naming the file and the field and
exit non-zero; ``hoi --debug ...`` shows the traceback instead.

One module for one concept, the command line, although it is long: every command's
options are declared here, side by side, so that one option name means one thing in
every command (``hoi --help`` lists the shared names) and the shared option types and
blocks (``FiniteFloat``, ``CommaList``, ``renamed``, ``quiet_option``) serve them all.
"""

from __future__ import annotations

import errno
import json
import sys
import traceback

import click

from hoidata import __version__
from hoidata import checks as B  # the bounds of the float options
from hoidata.errors import HoiError
from hoidata.progress import log_lines, progress_enabled


class HoiGroup(click.Group):
    """A click group that turns exceptions into one-line errors (unless --debug)."""

    def invoke(self, ctx: click.Context):
        # the command line below this group (click empties it while invoking): what Ctrl-C names
        below = [*getattr(ctx, "_protected_args", ()), *ctx.args]
        try:
            return super().invoke(ctx)
        except click.UsageError as err:  # a bad option or argument: one line too (click's usage block on --debug)
            if _debug(ctx):
                raise
            where = err.ctx.command_path if err.ctx is not None else ctx.command_path
            msg = " ".join(err.format_message().split())
            click.echo(f"error: {where}: {msg} (see '{where} --help')", err=True)
            ctx.exit(err.exit_code)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except HoiError as err:
            if _debug(ctx):
                raise
            click.echo(f"error: {err}", err=True)
            ctx.exit(err.exit_code)
        except KeyboardInterrupt:
            if _debug(ctx):
                traceback.print_exc()
            click.echo(_interrupted(ctx, below), err=True)
            ctx.exit(130)
        except Exception as err:  # an internal error: still one line, the traceback on --debug
            if _debug(ctx):
                raise
            full = _no_room(err)
            if full is not None:  # a disk full or a file-size limit: what to do, not an internal error
                click.echo(_no_room_line(ctx, below, full), err=True)
                ctx.exit(1)
            damaged = _codec_failure(err)
            if damaged is not None:  # a chunk that does not decode, read where no checked read names it
                click.echo(_codec_line(ctx, below, *damaged), err=True)
                ctx.exit(1)
            msg = " ".join(str(err).split()) or type(err).__name__
            click.echo(f"internal error: {type(err).__name__}: {msg} (rerun with --debug for the traceback)",
                       err=True)
            ctx.exit(1)


#: errnos of a write that found no room: a full disk, a file-size limit (``ulimit -f``), a quota
_NO_ROOM = {errno.ENOSPC: "no space left on the device", errno.EFBIG: "file too large (a file-size limit)",
            errno.EDQUOT: "disk quota exceeded"}


def _no_room(err: BaseException) -> OSError | None:
    """The ENOSPC / EFBIG / EDQUOT ``OSError`` behind ``err`` (itself, its cause or context),
    if any: dask's own errors after a failed write (``IOLoop is closed``) must not hide it."""
    seen = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if isinstance(err, OSError) and err.errno in _NO_ROOM:
            return err
        err = err.__cause__ or err.__context__
    return None


def _codec_failure(err: BaseException) -> tuple[str | None, str] | None:
    """``(array path or None, why)`` when ``err`` was raised while a zarr codec decoded a chunk
    (blosc's ``error during blosc decompression: -1``, zlib, numcodecs), else None. The array
    is the zarr ``Array`` whose read it was, found in the traceback."""
    import types

    frames, tb = [], err.__traceback__
    while isinstance(tb, types.TracebackType):
        frames.append(tb.tb_frame)
        tb = tb.tb_next
    files = [f.f_code.co_filename.replace("\\", "/") for f in frames]
    if not any("/zarr/codecs/" in f or "numcodecs" in f for f in files):
        return None
    array = None
    for fr in frames:
        obj = fr.f_locals.get("self")
        if type(obj).__module__.startswith("zarr.core.array") and isinstance(getattr(obj, "path", None), str):
            array = obj.path
    return array, " ".join(f"{type(err).__name__}: {err}".split())[:200]


def _codec_line(ctx: click.Context, args: list[str], array: str | None, why: str) -> str:
    sub = _sub_context(ctx, args)[1]
    store = sub.params.get("store") if sub is not None else None
    where = ": ".join(str(p) for p in (store, array or "an array") if p)
    return f"error: {where}: a chunk does not decode ({why}): a damaged store, hoi validate lists what is wrong"


def _sub_context(ctx: click.Context, args: list[str]):
    """(command, its parsed context or None) of the command line ``args`` below the root group."""
    cmd, sub = ctx.command, None
    try:
        while isinstance(cmd, click.Group) and args:
            name, cmd, args = cmd.resolve_command(ctx, args)
        sub = cmd.make_context(name, list(args), parent=ctx, resilient_parsing=True)
    except Exception:  # noqa: BLE001 - the caller's line still goes out, without the names
        pass
    return cmd, sub


def _no_room_line(ctx: click.Context, args: list[str], err: OSError) -> str:
    """One line for a write that found no room: the file (or the command's output), why, and
    how to go on (``--resume`` where the command has it)."""
    cmd, sub = _sub_context(ctx, args)
    where = err.filename
    if where is None and sub is not None:
        where = sub.params.get("out") or sub.params.get("store")
    how = "rerun with --resume to continue" if _has_resume(cmd) else "rerun the command"
    return (f"error: {where or 'output'}: write failed: {_NO_ROOM[err.errno]} ([Errno {err.errno}]); what was "
            f"written before is kept: free space (or raise the limit) and {how}")


def _debug(ctx: click.Context) -> bool:
    root = ctx.find_root()
    return bool((root.obj or {}).get("debug"))


def _has_resume(cmd) -> bool:
    return cmd is not None and any(p.name == "resume" for p in getattr(cmd, "params", []))


def _interrupted(ctx: click.Context, args: list[str]) -> str:
    """The one line for Ctrl-C (``args``: the command line below the root group): how to finish
    the run, where the command has --resume."""
    return "interrupted: rerun with --resume to continue" if _has_resume(_sub_context(ctx, args)[0]) else "interrupted"


class FiniteFloat(click.ParamType):
    """A float option that refuses NaN, infinities and values outside ``[min, max]`` (``min_open``
    / ``max_open``: strict bounds) with click's usage error (exit 2). ``click.FloatRange``
    accepts ``nan`` (it compares false with every bound), which then reached the commands and
    their attrs (``NaN`` in zarr.json is not JSON)."""

    name = "float"

    def __init__(self, min: float | None = None, max: float | None = None, min_open: bool = False,
                 max_open: bool = False):
        self.min, self.max, self.min_open, self.max_open = min, max, min_open, max_open

    def convert(self, value, param, ctx):
        from hoidata.checks import describe_range

        try:
            x = float(value)
        except (TypeError, ValueError, OverflowError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if x != x or x in (float("inf"), float("-inf")):
            self.fail(f"{value!r} is not a finite number (NaN and infinities are refused)", param, ctx)
        lo, hi = self.min, self.max
        if (lo is not None and (x < lo or (self.min_open and x == lo))) or \
                (hi is not None and (x > hi or (self.max_open and x == hi))):
            self.fail(f"{x:g} is not in the range {describe_range(lo, hi, self.min_open, self.max_open)}",
                      param, ctx)
        return x

    def get_metavar(self, param, ctx=None):  # click >= 8.2 passes ctx
        from hoidata.checks import describe_range

        return f"FLOAT {describe_range(self.min, self.max, self.min_open, self.max_open)}"

    def __repr__(self) -> str:
        return f"FiniteFloat({self.min}, {self.max})"


def renamed(old: str, new: str):
    """Keep ``old`` working as a hidden alias of the option ``new`` of a command for one release.

    Put it right under ``@cli.command(...)`` (above every ``@click.option``: it looks ``new``
    up among them). ``old`` takes the same type and ``multiple`` as ``new``, is left out of
    ``--help`` (``new``'s help ends with "(was OLD)"), and, when given, prints one line
    ``warning: hoi CMD: OLD is now NEW (...)`` on stderr and passes its value as ``new``'s.
    Both given is a usage error.
    """
    import functools

    from click.core import ParameterSource

    def decorate(f):
        params = getattr(f, "__click_params__", None) or []
        target = next((p for p in params if isinstance(p, click.Option) and new in p.opts), None)
        if target is None or target.is_flag or target.required:
            raise TypeError(f"renamed({old!r}, {new!r}) on {f.__name__}: no such optional, non-flag option")
        dest = "_was_" + old.lstrip("-").replace("-", "_")
        alias = click.Option([old, dest], type=target.type, multiple=target.multiple, nargs=target.nargs,
                             default=None, hidden=True)
        target.help = f"{target.help} (was {old})" if target.help else f"(was {old})"

        @functools.wraps(f)
        def run(*args, **kwargs):
            ctx = click.get_current_context()
            value = kwargs.pop(dest)
            if ctx.get_parameter_source(dest) is ParameterSource.COMMANDLINE:
                if ctx.get_parameter_source(target.name) is ParameterSource.COMMANDLINE:
                    raise click.UsageError(f"{old} and {new} are one option ({old} is its old name): give {new} only",
                                           ctx)
                click.echo(f"warning: {ctx.command_path}: {old} is now {new} (the old name goes in the next release)",
                           err=True)
                kwargs[target.name] = value
            return f(*args, **kwargs)

        run.__click_params__ = [*params, alias]
        return run

    return decorate


class CommaList(click.ParamType):
    """A comma-separated list: ``"a, b"`` -> ``["a", "b"]`` (items stripped; ``""`` -> ``[]``).

    ``item=int``: each item an integer, else click's usage error ``'1,x': comma-separated
    integers``. ``nonempty``: what an item is (``"view name"``); an empty item (``"a,"``) is
    then a usage error naming it, else it is kept as ``""`` for the command to refuse.
    """

    name = "text"  # the metavar in --help, as a plain text option's

    def __init__(self, item: type = str, nonempty: str | None = None):
        if item not in (str, int):
            raise TypeError(f"CommaList items are str or int, not {item!r}")
        self.item, self.nonempty = item, nonempty

    def convert(self, value, param, ctx):
        if isinstance(value, list):  # converted already (a default, a renamed option's value)
            return value
        items = [v.strip() for v in value.split(",")] if value else []
        if self.nonempty and any(not v for v in items):
            self.fail(f"{value!r}: an empty {self.nonempty}", param, ctx)
        if self.item is str:
            return items
        try:
            return [int(v) for v in items]
        except ValueError:
            self.fail(f"{value!r}: comma-separated integers", param, ctx)

    def __repr__(self) -> str:
        return f"CommaList({self.item.__name__})"


#: the type of a repeatable --view: each value a view or a comma-separated list of them
VIEWS = CommaList(nonempty="view name")
#: --iv of hoi eval and hoi report (docs/formats.md, "Intersection volume").
IV_HELP = ("Voxels of the object (2 mm) that IV counts inside the hand: solid (the object's volume inside "
           "the hand) or surface (the voxels its surface passes through, as trimesh's voxelized makes them: "
           "the IV of most hand-object papers, about 2 mm x the object surface inside the hand).")


def _view_list(values) -> list[str]:
    """The views of a repeatable ``--view`` (type :data:`VIEWS`), in order."""
    return [v for value in values for v in value]


def quiet_option(help: str = "No progress bar."):
    """Add ``--quiet`` to a command (put it where --quiet goes in the option list). The command
    runs under :func:`hoidata.progress.progress_enabled` ``(False)`` with --quiet, else ``(None)``
    (a bar when stderr is a terminal), and under :func:`hoidata.progress.log_lines`: the
    pipelines' sentences one line each on stderr, none with --quiet."""
    import functools

    def decorate(f):
        @functools.wraps(f)
        def run(*args, quiet: bool, **kwargs):
            with progress_enabled(False if quiet else None), log_lines(None if quiet else "stderr"):
                return f(*args, **kwargs)

        return click.option("--quiet", is_flag=True, help=help)(run)

    return decorate


def resume_or_overwrite(f):
    """A command's ``--resume`` and ``--overwrite`` both given: a usage error, before it runs."""
    import functools

    @functools.wraps(f)
    def run(*args, **kwargs):
        if kwargs.get("resume") and kwargs.get("overwrite"):
            raise click.UsageError("--resume and --overwrite exclude each other")
        return f(*args, **kwargs)

    return run


@click.group(name="hoi", cls=HoiGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="hoi")
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
@click.pass_context
def cli(ctx: click.Context, debug: bool) -> None:
    """hoi: 3D hand-object interaction data, from source files to refined motion.

    \b
    The path:
      hoi synth grab OUT              a synthetic GRAB-layout dataset (the embedded default)
      hoi prepare grab ROOT ...       GRAB root -> chunked Zarr store (schema v1)
      hoi perturb STORE --mode M      a perturbed view (noise on MANO parameters)
      hoi baseline STORE ...          temporal smoothing baselines -> predictions/NAME
      hoi eval STORE --view VIEW      MPJPE, MPVPE, IV, C-IoU, PD, acceleration vs the clean view
      hoi train STORE --out RUN       train HST-Net (or a registered model) on a perturbed view
      hoi refine STORE --checkpoint   refine a view with a trained model + MANO post-optimisation
      hoi report STORE --table 1      the paper's tables on this store
      hoi show STORE --sequence S     an offline HTML page, PNG grid or GIF of a sequence
      hoi plot RUN / --eval FILE      training curves / metric bars
      hoi export STORE --sequence S   per-frame hand and object meshes (PLY/OBJ) for MeshLab/Blender
      hoi inspect STORE / validate    what a store holds (--sequences: each sequence-hand) / check it

    \b
    Option names (the same in every command):
      --split S          one split          --splits a,b    several (comma-separated)
      --view V           a view (repeatable where a command takes several; show also takes a,b)
      --workers N        dask worker processes; DataLoader workers are --loader-workers
      --split-file FILE  a JSON file mapping split -> names (prepare)
    A renamed option keeps its old name, hidden, for one release (a warning says the new one).

    Stores are in metres; reports in mm, cm^3 and %. Run `hoi COMMAND --help` for details.
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    from pipelines.runner import set_debug

    set_debug(debug)  # dask's own logs on stderr only with --debug


# --------------------------------------------------------------------------- synth


@cli.group()
def synth() -> None:
    """Write synthetic datasets in the real source layouts (no licensed data needed)."""


@synth.command("grab")
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--subjects", default=2, show_default=True, type=click.IntRange(1, 10), help="Subjects s1..sN.")
@click.option("--sequences-per-subject", default=6, show_default=True, type=click.IntRange(1, 200),
              help="Sequences written for each subject.")
@click.option("--frames", default=480, show_default=True, type=click.IntRange(120, 20000),
              help="Source frames per sequence (120 fps).")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed; the same seed writes byte-identical files.")
@click.option("--full-size", is_flag=True,
              help="GRAB's real proportions (20-50k-vertex contact meshes, 500-4,500-frame sequences) for benchmarks.")
def synth_grab_cmd(out, subjects, sequences_per_subject, frames, seed, full_size):
    """Write a synthetic GRAB root at OUT: grab/s*/<obj>_<intent>_<k>.npz, tools/ meshes,
    and a synthetic MANO-format hand model in OUT/mano/ (our own, never the licensed one).

    \b
    Example:
      hoi synth grab data/grab-synth --seed 0
      hoi prepare grab data/grab-synth --mano data/grab-synth/mano --out data/grab.zarr
    """
    from pipelines.synth import synth_grab

    summary = synth_grab(out, subjects=subjects, sequences_per_subject=sequences_per_subject,
                         frames=frames, seed=seed, full_size=full_size)
    click.echo(f"wrote synthetic GRAB root: {out}")
    click.echo(f"  {summary.get('n_sequences')} sequences, {summary.get('n_frames')} source frames (120 fps), "
               f"{len(summary.get('objects', []))} objects, {summary.get('bytes', 0) / 1e6:.1f} MB")
    click.echo(f"  MANO model: {out}/mano/MANO_RIGHT.pkl, MANO_LEFT.pkl")


@synth.command("ho3d")
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--sequences", default=3, show_default=True, type=click.IntRange(1, 12), help="Train sequences.")
@click.option("--frames", default=300, show_default=True, type=click.IntRange(20, 5000),
              help="Frames per sequence (300 leaves every split clips of >= 30 frames after the filters).")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed; the same seed writes byte-identical files.")
def synth_ho3d_cmd(out, sequences, frames, seed):
    """Write a synthetic HO3D v3-layout root at OUT: train/<SEQ>/meta/NNNN.pkl (real keys; a few
    unannotated frames hold None), evaluation/, train.txt / evaluation.txt, YCB-style
    models/<objName>/textured_simple.obj and a synthetic MANO-format model in OUT/mano/.
    Coordinates: the OpenGL camera frame (z < 0); object pose v = R(objRot) v_model + objTrans.
    """
    from pipelines.synth import synth_ho3d

    summary = synth_ho3d(out, sequences=sequences, frames=frames, seed=seed)
    click.echo(f"wrote synthetic HO3D root: {out} ({summary.get('n_files')} files, "
               f"{summary.get('bytes', 0) / 1e6:.1f} MB; train sequences {', '.join(summary['train'])})")


# --------------------------------------------------------------------------- mano


@cli.command("mano")
@click.argument("path", type=click.Path(exists=True))
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def mano_cmd(path, as_json):
    """Load a MANO model (file, folder with MANO_*.pkl, or folder with mano/) and describe it.

    Reads the official files without chumpy (restricted unpickler) and runs one forward pass.
    """
    from pipelines.mano_info import describe_mano

    info = describe_mano(path)
    if as_json:
        click.echo(json.dumps(info, indent=2))
        return
    for side, d in info.items():
        click.echo(f"{side}: {d['path']}")
        click.echo(f"  sha256 {d['sha256']}")
        click.echo(f"  {d['vertices']} vertices, {d['faces']} faces, {d['joints']} joints + 5 tips")
        click.echo(f"  rest hand length (wrist to middle tip): {d['hand_length_mm']:.1f} mm")


# --------------------------------------------------------------------------- prepare


@cli.group()
def prepare() -> None:
    """Convert a source dataset into a hoi store (Zarr v3, schema 1)."""


def _parallel_options(f):
    f = click.option("--scheduler", default=None, metavar="ADDRESS",
                     help="An existing dask distributed scheduler (tcp://host:port) instead of a local cluster.")(f)
    f = click.option("--workers", default=None, type=click.IntRange(0, 256),
                     help="Local dask worker processes (default: the cores available; 0 = run in this process).")(f)
    return f


def _echo_prepared(out: str, summary: dict) -> None:
    """What a prepare wrote, per split."""
    if summary.get("already_complete"):
        click.echo(f"{out}: already complete")
        return
    click.echo(f"wrote {out} in {summary['elapsed_s']:.1f} s")
    width = max([5] + [len(s) for s in summary["splits"]])
    for split, d in summary["splits"].items():
        click.echo(f"  {split:<{width}} {d['frames']:>7} frames  {d['sequences']:>4} sequences  {d['clips']:>4} clips  "
                   f"{d['windows']:>5} windows")
    for f in summary.get("skipped", []):
        click.echo(f"  skipped: {f}")


def _prepare_options(*, mano_help: str, step: int, step_max: int, step_help: str, distance_help: str,
                     split_file_help: str, after_mano=(), after_step=(), after_split_file=()):
    """The options `prepare grab` and `prepare ho3d` share, in their --help order; each
    command's own options go in the slots after --mano, --step and --split-file."""
    options = [
        click.option("--mano", required=True, type=click.Path(), help=mano_help),
        *after_mano,
        click.option("--out", required=True, type=click.Path(), help="Store to write (NAME.zarr)."),
        click.option("--step", default=step, show_default=True, type=click.IntRange(1, step_max), help=step_help),
        *after_step,
        click.option("--max-distance", default=0.15, show_default=True, type=FiniteFloat(0, None, min_open=True),
                     help=distance_help),
        click.option("--points", default=8000, show_default=True, type=click.IntRange(16, 1_000_000),
                     help="Object surface samples per object."),
        click.option("--window", default=30, show_default=True, type=click.IntRange(1, 10_000),
                     help="Window length (frames)."),
        click.option("--stride", default=15, show_default=True, type=click.IntRange(1, 10_000),
                     help="Window stride (frames)."),
        click.option("--split-file", "splits_file", default=None, type=click.Path(), help=split_file_help),
        *after_split_file,
        click.option("--seed", default=0, show_default=True, type=int, help="Seed of the object surface sampling."),
        click.option("--chunk", default=256, show_default=True, type=click.IntRange(1, 1 << 20),
                     help="Frames per Zarr chunk of every per-frame array."),
        _parallel_options,
        click.option("--resume", is_flag=True, help="Finish an interrupted run (same options) instead of refusing."),
        click.option("--overwrite", is_flag=True, help="Replace an existing store."),
        click.option("--skip-bad", is_flag=True, help="Skip (and list in the store's attrs) sequences with bad input."),
        quiet_option(),
        resume_or_overwrite,
    ]

    def decorate(f):
        for option in reversed(options):
            f = option(f)
        return f

    return decorate


@prepare.command("grab")
@renamed("--splits", "--split-file")
@click.argument("root", type=click.Path())
@_prepare_options(
    mano_help="MANO model: a file, a folder with MANO_RIGHT.pkl/MANO_LEFT.pkl, or a folder with mano/.",
    step=4, step_max=120, step_help="Keep every STEP-th source frame (120 fps -> 30 fps).",
    distance_help="Drop frames whose wrist centre is farther than this from the object (metres).",
    split_file_help="JSON file mapping split -> object names (default: the TOCH/GRAB split by object).",
    after_step=[click.option("--hands", default="both", show_default=True,
                             type=click.Choice(["both", "right", "left"]),
                             help="Hands to extract; left hands are mirrored (x -> -x) to the right-hand convention.")],
    after_split_file=[click.option("--subjects", default=None, type=CommaList(),
                                   help="Comma-separated subjects to include, e.g. s1,s2 (default: all).")])
def prepare_grab_cmd(root, mano, out, step, hands, max_distance, points, window, stride, splits_file, subjects,
                     seed, chunk, workers, scheduler, resume, overwrite, skip_bad):
    """Convert the GRAB root ROOT (holding grab/ and tools/, or ROOT/grab) into a store.

    \b
    Per sequence and hand: keep every STEP-th frame; drop frames where the other hand
    touches the object; MANO forward with the subject's hand template (24 PCA comps,
    flat mean); pose the object (world = local @ R + t); mirror left hands; drop frames
    whose wrist is farther than --max-distance from the object; cut clips of at least
    --window frames; compute the closest-object-point features.

    \b
    Example:
      hoi synth grab data/grab-synth
      hoi prepare grab data/grab-synth --mano data/grab-synth/mano --out data/grab.zarr
      hoi inspect data/grab.zarr
    """
    from pipelines.prepare import PrepareParams, load_splits, prepare_grab

    params = PrepareParams(step=step, hands=hands, max_distance=max_distance, points=points, window=window,
                           stride=stride, splits=load_splits(splits_file), subjects=tuple(subjects or ()),
                           seed=seed, chunk=chunk, skip_bad=skip_bad)
    summary = prepare_grab(root, mano, out, params=params, workers=workers, scheduler=scheduler, resume=resume,
                           overwrite=overwrite)
    _echo_prepared(out, summary)


@prepare.command("ho3d")
@renamed("--splits", "--split-file")
@click.argument("root", type=click.Path())
@_prepare_options(
    mano_help="MANO model (MANO_RIGHT.pkl, or its folder).",
    step=1, step_max=100, step_help="Keep every STEP-th frame id.",
    distance_help="Drop frames whose wrist centre (evaluation split: the root joint) is farther than this "
                  "from the object (metres).",
    split_file_help="JSON file mapping split -> sequence names (default: by sequence prefix, see docs/formats.md).",
    after_mano=[click.option("--models", required=True, type=click.Path(),
                             help="YCB models folder: <objName>/textured_simple.obj.")],
    after_step=[click.option("--fps", default=30.0, show_default=True, type=FiniteFloat(0, B.FPS_MAX, min_open=True),
                             help="Source frame rate recorded in the store.")],
    after_split_file=[click.option(
        "--include-evaluation", is_flag=True,
        help="Also write the split 'evaluation': HO3D's evaluation set (evaluation.txt) with object poses, "
             "the hand's root joint and bounding box, clips and windows, but no hand ground truth; import "
             "a tracker's output into it with `hoi refine --tracker ... --split evaluation`. The GT "
             "splits are unchanged.")])
def prepare_ho3d_cmd(root, mano, models, out, step, fps, max_distance, points, window, stride, splits_file,
                     include_evaluation, seed, chunk, workers, scheduler, resume, overwrite, skip_bad):
    """Convert the HO3D root ROOT (train/, train.txt) into a store with the same contract and
    stages as GRAB: frames listed in train.txt and annotated, MANO with the full pose and
    betas, objects posed from HO3D's column convention (stored rotation = R^T), the distance
    filter, clips of consecutive frame ids, windows and features. "world" is HO3D's OpenGL
    camera frame.

    With --include-evaluation the evaluation set (no hand ground truth) becomes the split
    'evaluation' (frames whose root joint lies within --max-distance of the object, clips,
    windows), for refining a tracker's output; eval, train, baseline and perturb refuse it.

    \b
    Example:
      hoi synth ho3d data/ho3d-synth --frames 300
      hoi prepare ho3d data/ho3d-synth --mano data/ho3d-synth/mano --models data/ho3d-synth/models --out data/ho3d.zarr
    With the evaluation set, then a tracker's output refined (one npz per sequence; docs/formats.md
    has a runnable example that writes a stand-in tracker_out/ from the store):
      hoi prepare ho3d data/ho3d-synth --mano data/ho3d-synth/mano --models data/ho3d-synth/models \\
          --out data/ho3d-eval.zarr --include-evaluation
      hoi refine data/ho3d-eval.zarr --tracker tracker_out/ --split evaluation --name mytracker
      hoi refine data/ho3d-eval.zarr --checkpoint runs/ho3d/best.pt --view perturbed/mytracker \\
          --split evaluation --name mytracker-hst
    """
    from pipelines.prepare import PrepareParams, load_splits, prepare_ho3d

    params = PrepareParams(step=step, hands="right", max_distance=max_distance, points=points, window=window,
                           stride=stride, splits=load_splits(splits_file, "sequence"), seed=seed, chunk=chunk,
                           skip_bad=skip_bad, include_evaluation=include_evaluation)
    summary = prepare_ho3d(root, mano, models, out, params=params, fps=fps, workers=workers, scheduler=scheduler,
                           resume=resume, overwrite=overwrite)
    _echo_prepared(out, summary)


# --------------------------------------------------------------------------- perturb / features


@cli.command("perturb")
@click.argument("store", type=click.Path())
@click.option("--mode", required=True, type=click.Choice(["translation", "pose", "balanced"]),
              help="translation: sigma_t 0.01 m; pose: 0.3 on the PCA coefficients; balanced: 0.01 m, 0.05 rad, 0.3.")
@click.option("--sigma-trans", type=FiniteFloat(0, B.SIGMA_TRANS_MAX_M), default=None,
              help="Override the translation sigma (metres).")
@click.option("--sigma-rot", type=FiniteFloat(0, B.SIGMA_ROT_MAX), default=None,
              help="Override the global-orientation sigma (radians).")
@click.option("--sigma-pose", type=FiniteFloat(0, B.SIGMA_POSE_MAX), default=None,
              help="Override the hand-pose sigma (per PCA coefficient).")
@click.option("--name", default=None, help="View name: perturbed/NAME (default: the mode).")
@click.option("--seed", default=0, show_default=True, type=int,
              help="Noise seed; a frame's noise depends only on (seed, split, frame index).")
@click.option("--splits", default=None, type=CommaList(),
              help="Comma-separated splits (default: every split with hand ground truth).")
@click.option("--mano", default=None, type=click.Path(),
              help="MANO model (default: the files recorded when the store was prepared; sha256 must match).")
@_parallel_options
@click.option("--resume", is_flag=True, help="Finish an interrupted run of the same view and options.")
@click.option("--overwrite", is_flag=True, help="Replace an existing view of that name.")
@quiet_option()
@resume_or_overwrite
def perturb_cmd(store, mode, sigma_trans, sigma_rot, sigma_pose, name, seed, splits, mano, workers, scheduler,
                resume, overwrite):
    """Add a perturbed view STORE/<split>/perturbed/NAME: i.i.d. Gaussian noise per frame on the
    MANO parameters of the clean hand, then MANO forward (left hands mirrored like the clean
    view) and the closest-point features the network reads.

    \b
    Example:
      hoi perturb data/grab.zarr --mode balanced --seed 0
      hoi perturb data/grab.zarr --mode translation --sigma-trans 0.02 --name translation-0.02
    """
    from hoidata.perturb import mode_sigmas
    from pipelines.perturb import perturb_store

    sig = mode_sigmas(mode, sigma_trans, sigma_rot, sigma_pose)
    with log_lines("stdout"):  # its sentence (a complete view, with --resume) on stdout, --quiet or not
        summary = perturb_store(store, mode=mode, sigmas=sig, name=name, seed=seed, splits=splits or None,
                                mano=mano, workers=workers, scheduler=scheduler, resume=resume, overwrite=overwrite)
    click.echo(f"wrote {summary['view']} (trans {sig.trans} m, rot {sig.rot} rad, pose {sig.pose}, seed {seed})")
    for split, n in summary["splits"].items():
        click.echo(f"  {split:<5} {n:>7} frames")


@cli.command("features")
@click.argument("store", type=click.Path())
@click.option("--view", default="clean", show_default=True, help="clean, perturbed/NAME or predictions/NAME.")
@click.option("--anchor", default="closest-vertex", show_default=True,
              type=click.Choice(["closest-vertex", "object-center", "bbox-corners"]),
              help="The paper's Tab. 3 anchors: nearest object point, object centre, or the 8 bounding-box corners.")
@click.option("--splits", default=None, type=CommaList(),
              help="Comma-separated splits (default: every split holding VIEW; clean: every split with ground truth).")
@quiet_option()
def features_cmd(store, view, anchor, splits):
    """(Re)compute the hand-centric features of VIEW with another anchor into
    features/<anchor>_offset (closest-vertex recomputes features/closest_offset and _index).

    \b
    Example:
      hoi features data/grab.zarr --view perturbed/balanced --anchor object-center
    """
    from pipelines.features import compute_features

    out = compute_features(store, view=view, anchor=anchor, splits=splits or None)
    click.echo(f"wrote {out['array']} of view {view} in {', '.join(out['splits'])}")


# --------------------------------------------------------------------------- baselines / eval


@cli.command("baseline")
@click.argument("store", type=click.Path())
@click.option("--view", required=True, help="Input view, e.g. perturbed/balanced.")
@click.option("--method", required=True, type=click.Choice(["identity", "gaussian", "savgol"]),
              help="identity (the input as is), a Gaussian filter or a Savitzky-Golay filter along time.")
@click.option("--name", default=None, help="Output view predictions/NAME (default: the method).")
@click.option("--sigma", default=2.0, show_default=True, type=FiniteFloat(0, B.GAUSS_SIGMA_MAX, min_open=True),
              help="Gaussian sigma, frames.")
@click.option("--window", default=9, show_default=True, type=click.IntRange(3, 999),
              help="Savitzky-Golay window, frames (odd).")
@click.option("--polyorder", default=2, show_default=True, type=click.IntRange(0, 10),
              help="Savitzky-Golay polynomial order.")
@click.option("--frame", default="world", show_default=True, type=click.Choice(["world", "object"]),
              help="Smooth world coordinates, or each frame in the object's own frame (posed back after).")
@click.option("--splits", default=None, type=CommaList(),
              help="Comma-separated splits (default: every split with hand ground truth).")
@click.option("--overwrite", is_flag=True, help="Replace an existing prediction view of that name.")
@quiet_option()
def baseline_cmd(store, view, method, name, sigma, window, polyorder, frame, splits, overwrite):
    """Smooth VIEW along time inside each clip (never across clips) into predictions/NAME:
    the non-learned floor a refiner must beat.

    \b
    Example:
      hoi baseline data/grab.zarr --view perturbed/balanced --method gaussian --sigma 2 --name gauss2
      hoi baseline data/grab.zarr --view perturbed/balanced --method gaussian --sigma 6 --frame object --name gauss6-obj
    """
    from pipelines.baseline import run_baseline

    out = run_baseline(store, view=view, method=method, name=name, splits=splits or None, sigma=sigma,
                       window=window, polyorder=polyorder, frame=frame, overwrite=overwrite)
    click.echo(f"wrote {out['view']} ({method}) in {', '.join(out['splits'])}")


@cli.command("eval")
@renamed("--pred", "--view")
@click.argument("store", type=click.Path())
@click.option("--split", default="test", show_default=True, help="Split to evaluate.")
@click.option("--view", "views", multiple=True, type=VIEWS,
              help="A view to compare with the clean view (repeatable, or comma-separated; default: every view "
                   "of the split).")
@click.option("--frames-sample", default=None, type=click.IntRange(1, None),
              help="Compute IV, C-IoU and PD on a seeded sample of this many frames (the report says so).")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the frame sample.")
@click.option("--mano", default=None, type=click.Path(), help="MANO model (for the hand faces; default: as recorded).")
@click.option("--tips", type=click.Choice(["mano", "ho3d", "none"]), default="mano", show_default=True,
              help="Fingertips (joints 16-20) of MPJPE and Accel: the store's (vertices 745, 317, 444, 556, 673), "
                   "HO3D's handJoints3D convention (744, 333, 444, 555, 672), for view and clean hand alike, or "
                   "none (the 16 MANO joints, smplx's joint set).")
@click.option("--iv", "iv", type=click.Choice(["solid", "surface"]), default="solid", show_default=True,
              help=IV_HELP)
@_parallel_options
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object per view instead of the table.")
@quiet_option()
def eval_cmd(store, split, views, frames_sample, seed, mano, tips, iv, workers, scheduler, as_json):
    """Compare views of SPLIT with its clean view: MPJPE and MPVPE (mm, unaligned, world frame),
    IV (cm^3, the object's 2 mm voxels, solid or surface (--iv), inside the wrist-sealed hand),
    C-IoU (%, contact = signed distance within +-2 mm), PD (mm, deepest hand vertex inside the
    object) and the acceleration error (mm/frame^2, inside clips).

    \b
    Example:
      hoi eval data/grab.zarr --view perturbed/balanced --view predictions/gaussian
    """
    from pipelines.evaluate import evaluate_store, format_table

    res = evaluate_store(store, split=split, views=_view_list(views) or None, frames_sample=frames_sample, seed=seed,
                         mano=mano, workers=0 if workers is None and scheduler is None else workers,
                         scheduler=scheduler, tips=tips, iv=iv)
    if as_json:
        click.echo(json.dumps({"split": res["split"], "frames_geometric": res["frames_geometric"],
                               "sampled": res["sampled"], "tips": res["tips"], "iv_voxels": res["iv_voxels"],
                               "views": res["views"]}, indent=2))
    else:
        click.echo(format_table(res))


# --------------------------------------------------------------------------- train


@cli.command("train")
@renamed("--workers", "--loader-workers")
@click.argument("store", type=click.Path())
@click.option("--view", default="perturbed/balanced", show_default=True, help="Input view to refine (the paper trains on balanced).")
@click.option("--out", required=True, type=click.Path(), help="Run folder: config.json, log.jsonl, last.pt, best.pt.")
@click.option("--online-noise", default=None, metavar="TASKS",
              help="Train on the clean hand with fresh noise every epoch instead of VIEW's fixed noise: a task "
                   "(translation, pose, balanced) or a comma list that each window draws from per epoch; VIEW "
                   "still validates (docs/hstnet.md).")
@click.option("--train-split", default="train", show_default=True, help="Split whose windows train the model.")
@click.option("--val-split", default="val", show_default=True,
              help="Split that validates (skipped when the store lacks it or its view).")
@click.option("--model", "model_name", default="hstnet", show_default=True,
              help="A registered model (built-in: hstnet; plugins via the hoi.models entry points).")
@click.option("--preset", default="paper", show_default=True, type=click.Choice(["paper", "small", "tiny"]),
              help="paper: the paper's sizes; small: a CPU-hour model; tiny: CPU smoke runs and tests.")
@click.option("--config", "config_file", default=None, type=click.Path(exists=True),
              help="JSON file of model config overrides (e.g. {\"spatial\": \"pointnet\"}).")
@click.option("--spatial", default=None, type=click.Choice(["hierarchical", "pointnet"]), help="Tab. 4 ablation.")
@click.option("--temporal", default=None, type=click.Choice(["long-short", "short-long", "long-only"]),
              help="Tab. 4 ablation.")
@click.option("--anchor", default="closest-vertex", show_default=True,
              type=click.Choice(["closest-vertex", "object-center", "bbox-corners"]),
              help="Tab. 3: which features array of the view to read.")
@click.option("--steps", default=None, type=click.IntRange(1, None), help="Optimiser steps (default: --epochs).")
@click.option("--epochs", default=None, type=click.IntRange(1, None), help="Epochs when --steps is not given (default 1).")
@click.option("--batch-size", default=32, show_default=True, type=click.IntRange(1, None))
@click.option("--lr", default=3e-4, show_default=True, type=FiniteFloat(0, B.LR_MAX, min_open=True),
              help="Adam learning rate.")
@click.option("--weight-decay", default=1e-6, show_default=True, type=FiniteFloat(0, B.WEIGHT_DECAY_MAX))
@click.option("--ema", default=None, metavar="DECAY", type=FiniteFloat(0, 1, min_open=True, max_open=True),
              help="Decay per step of an exponential moving average of the weights (e.g. 0.995): validation, "
                   "best.pt and the model last.pt hands to hoi refine are the average (docs/hstnet.md, "
                   "\"Weight averaging\").")
@click.option("--device", default="auto", show_default=True, type=click.Choice(["auto", "cpu", "cuda"]))
@click.option("--amp", is_flag=True, help="Mixed precision (bfloat16 on CPU, float16 on CUDA).")
@click.option("--loader-workers", "workers", default=0, show_default=True, type=click.IntRange(0, 64),
              help="torch DataLoader worker processes (0: load in this process).")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--val-every", default=200, show_default=True, type=click.IntRange(1, None), help="Steps between validations and checkpoints.")
@click.option("--log-every", default=10, show_default=True, type=click.IntRange(1, None))
@click.option("--resume", is_flag=True, help="Continue RUN/last.pt (optimiser, step, epoch position, RNG).")
@click.option("--overwrite", is_flag=True,
              help="Replace the previous hoi run in RUN (its config.json, log.jsonl, last.pt, best.pt); a folder "
                   "hoi did not write is refused even so.")
@quiet_option("No progress display.")
@resume_or_overwrite
def train_cmd(store, view, out, online_noise, train_split, val_split, model_name, preset, config_file, spatial, temporal, anchor, steps, epochs,
              batch_size, lr, weight_decay, ema, device, amp, workers, seed, val_every, log_every, resume, overwrite):
    """Train a refiner on STORE: windows of VIEW (input) against the clean view (target).

    \b
    Example (CPU smoke run):
      hoi train data/grab.zarr --view perturbed/balanced --out runs/tiny --preset tiny --steps 200
    Fresh noise every epoch, the three perturbation modes mixed (validated on VIEW):
      hoi train data/grab.zarr --online-noise translation,pose,balanced --out runs/mix --preset small
    Multi-GPU:
      torchrun --nproc_per_node 4 -m hstnet.train data/grab.zarr --out runs/paper
    """
    from hstnet.train import TrainConfig, model_overrides, train

    overrides = model_overrides(config_file, spatial, temporal)  # one reading of --config for both entry points
    cfg = TrainConfig(store=store, view=view, out=out, online_noise=online_noise, train_split=train_split,
                      val_split=val_split,
                      model=model_name, preset=preset, model_overrides=overrides, anchor=anchor, steps=steps,
                      epochs=epochs, batch_size=batch_size, lr=lr,
                      weight_decay=weight_decay, ema=ema, device=device, amp=amp, workers=workers, seed=seed,
                      val_every=val_every, log_every=log_every)
    with log_lines("stderr"):  # its sentences with --quiet too
        res = train(cfg, resume=resume, overwrite=overwrite)
    click.echo(f"run {res['out']}: step {res['step']}, best val MPJPE {res['best_val_mpjpe_mm']:.2f} mm")


@cli.command("refine")
@click.argument("store", type=click.Path())
@click.option("--checkpoint", default=None, type=click.Path(), help="A run's best.pt or last.pt.")
@click.option("--tracker", "trackers", multiple=True, type=click.Path(exists=True),
              help="Import a tracker's output (npz per sequence, or a folder of them; see docs/formats.md) as "
                   "perturbed/NAME first, then refine it when --checkpoint is given.")
@click.option("--view", default="perturbed/balanced", show_default=True, help="Input view to refine.")
@click.option("--split", default="test", show_default=True)
@click.option("--name", default="hstnet", show_default=True, help="Output view predictions/NAME (and NAME-coarse).")
@click.option("--post-opt/--no-post-opt", default=True, show_default=True,
              help="Fit MANO to the coarse vertices per clip (shape shared, smoothness terms).")
@click.option("--iterations", default=200, show_default=True, type=click.IntRange(1, 100000),
              help="Post-optimisation: most Adam iterations per clip (stops earlier when the loss stalls).")
@click.option("--w-accel", default=1.0, show_default=True, type=FiniteFloat(0, B.POSTOPT_WEIGHT_MAX),
              help="Post-optimisation joint-acceleration weight.")
@click.option("--w-pose-vel", default=10.0, show_default=True, type=FiniteFloat(0, B.POSTOPT_WEIGHT_MAX),
              help="Post-optimisation pose-velocity weight.")
@click.option("--stride", default=15, show_default=True, type=click.IntRange(1, 1000), help="Window stride, frames.")
@click.option("--batch-size", default=16, show_default=True, type=click.IntRange(1, 4096))
@click.option("--device", default="cpu", show_default=True, type=click.Choice(["cpu", "cuda"]))
@click.option("--mano", default=None, type=click.Path(), help="MANO model (default: as recorded in the store).")
@click.option("--overwrite", is_flag=True, help="Replace existing prediction views of that name.")
@click.option("--resume", is_flag=True, help="Finish an interrupted refine of the same views and options.")
@quiet_option()
@resume_or_overwrite
def refine_cmd(store, checkpoint, trackers, view, split, name, post_opt, iterations, w_accel, w_pose_vel, stride,
               batch_size, device, mano, overwrite, resume):
    """Refine VIEW of SPLIT with a trained model: overlapping windows over every clip
    (blended, clip ends covered), then MANO post-optimisation.

    \b
    Example:
      hoi refine data/grab.zarr --checkpoint runs/tiny/best.pt --view perturbed/balanced --name tiny
      hoi eval data/grab.zarr --view perturbed/balanced --view predictions/tiny-coarse --view predictions/tiny
    A tracker's output on HO3D's evaluation set (prepare ho3d --include-evaluation; no hand
    ground truth there, so no hoi eval; a runnable example in docs/formats.md):
      hoi refine data/ho3d-eval.zarr --tracker tracker_out/ --split evaluation --name mytracker
      hoi refine data/ho3d-eval.zarr --checkpoint runs/ho3d/best.pt --view perturbed/mytracker \\
          --split evaluation --name mytracker-hst
    """
    from hstnet.postopt import PostOptConfig
    from pipelines.refine import refine_store

    if trackers:
        from pipelines.tracker import import_tracker

        imp = import_tracker(store, list(trackers), split=split, name=name, mano=mano, overwrite=overwrite)
        click.echo(f"imported {imp['files']} tracker file(s) as {imp['view']} ({imp['frames']} frames)")
        view = imp["view"]
    if not checkpoint:
        if trackers:
            return
        raise click.UsageError("--checkpoint is required (unless only importing with --tracker)")
    res = refine_store(store, checkpoint=checkpoint, view=view, split=split, name=name, post_opt=post_opt,
                       postopt=PostOptConfig(iterations=iterations, w_accel=w_accel, w_pose_vel=w_pose_vel),
                       stride=stride, batch_size=batch_size, device=device, mano=mano, overwrite=overwrite,
                       resume=resume)
    click.echo(f"wrote {res['view']}" + (f" and {res['coarse_view']}" if post_opt else "") + f" ({res['frames']} frames)")
    click.echo(f"  network {res['network_s_per_30_frames'] * 1000:.0f} ms per 30-frame window"
               + (f"; post-optimisation {res['post_opt_s_per_30_frames'] * 1000:.0f} ms per 30 frames, "
                  f"{res['post_opt_iterations_mean']:.0f} iterations per clip on average" if post_opt else ""))


@cli.command("report")
@click.argument("store", type=click.Path())
@click.option("--table", default=1, show_default=True, type=click.Choice(["1", "3", "4", "5"]),
              help="1: five GRAB tasks with baselines; 3/4: balanced, one row per checkpoint (4 adds "
                   "w/o post-optimization); 5: balanced on a store prepared with --max-distance 0.30.")
@click.option("--checkpoint", "checkpoints", multiple=True, type=click.Path(exists=True),
              help="A trained model (repeatable; trained on balanced, as the paper).")
@click.option("--split", default="test", show_default=True)
@click.option("--seed", default=0, show_default=True, type=int, help="Perturbation and sampling seed.")
@click.option("--frames-sample", default=None, type=click.IntRange(1, None), help="Seeded sample for IV/C-IoU/PD.")
@click.option("--iterations", default=200, show_default=True, type=click.IntRange(1, 100000),
              help="Post-optimisation iterations per clip.")
@click.option("--smoke", is_flag=True, help="Label the table as a smoke run (tiny model, tiny data).")
@click.option("--tips", type=click.Choice(["none", "mano", "ho3d"]), default="none", show_default=True,
              help="Joints of MPJPE and Accel: none = the 16 MANO joints, the paper's (smplx's MANO has no "
                   "fingertips); mano / ho3d add the five tips as hoi eval --tips does.")
@click.option("--iv", "iv", type=click.Choice(["surface", "solid"]), default="surface", show_default=True,
              help=IV_HELP + " surface is the paper's.")
@click.option("--keep-views", is_flag=True,
              help="Write the report's views into STORE (per task a perturbed view, one prediction per baseline "
                   "and two per checkpoint: 30 views for Table 1 with one checkpoint, each about as large as "
                   "the split's clean hand) and reuse the perturbed ones on a rerun. Without it they are made "
                   "in a scratch store in the temp folder (TMPDIR) and removed, and STORE is only read.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@quiet_option("No progress bar and no progress sentences (the table still prints).")
def report_cmd(store, table, checkpoints, split, seed, frames_sample, iterations, smoke, tips, iv, keep_views,
               as_json):
    """Regenerate the layout of the paper's Table 1, 3, 4 or 5 on STORE: the seeded perturbed
    views, baselines and refined predictions it needs are made in a scratch store (a copy of
    the split's clean arrays, removed at the end; STORE may be an fsspec URL) unless
    --keep-views writes them into STORE.

    \b
    Example:
      hoi report data/grab.zarr --table 1 --checkpoint runs/small/best.pt
    """
    from pipelines.report import report

    res = report(store, table=int(table), checkpoints=list(checkpoints), split=split, seed=seed,
                 frames_sample=frames_sample, post_opt_iterations=iterations, smoke=smoke, keep_views=keep_views,
                 tips=tips, iv=iv)
    if as_json:
        click.echo(json.dumps([{"title": t["title"], "rows": {t["labels"].get(v, v): m for v, m in
                                                               t["result"]["views"].items()}} for t in res["tasks"]],
                              indent=2))
    else:
        click.echo(res["text"])


# --------------------------------------------------------------------------- show


class FrameSpec(click.ParamType):
    """``--frames`` of hoi show: ``0,10,20`` or ``A:B`` (:func:`pipelines.show.parse_frames`);
    anything else is click's usage error."""

    name = "text"

    def convert(self, value, param, ctx):
        if not isinstance(value, str):  # converted already
            return value
        from pipelines.show import parse_frames

        try:
            return parse_frames(value)
        except ValueError as err:
            self.fail(f"{value!r}: {err}", param, ctx)


@cli.command("show")
@renamed("--views", "--view")
@click.argument("store", type=click.Path())
@click.option("--split", default="test", show_default=True)
@click.option("--sequence", required=True,
              help="A sequences/name of the split, e.g. s1/mug_drink_1 (hoi inspect STORE --sequences lists them).")
@click.option("--hand", default=None, type=click.Choice(["right", "left"]),
              help="The sequence's hand (default: its only one; a sequence with both hands in the split needs it).")
@click.option("--view", "views", multiple=True, default=("clean",), show_default=True, type=VIEWS,
              help="A view to show (repeatable, or comma-separated: clean,perturbed/balanced,predictions/hst).")
@click.option("--out", required=True, type=click.Path(),
              help="FILE.html: an offline interactive page (about 2.5-4 KB per frame and view: 0.05 mm int16 steps, "
                   "delta-coded and deflated; 93 frames x 2 views of the synthetic GRAB store: 0.6 MB); "
                   "FILE.png: a grid of chosen frames x views; "
                   "FILE.gif: an animation (offscreen renders, no display needed). An existing file is replaced "
                   "when it is of that format (a page of hoi show, a PNG, a GIF); never a link or a folder.")
@click.option("--frames", default=None, type=FrameSpec(),
              help="Frames within the sequence (0-based): comma-separated (0,10,20) or a range A:B (frames A..B-1; "
                   "40: or :80). HTML: the page holds only them (framing, slider, timeline); PNG: one row each "
                   "(default 3 evenly spaced); GIF: its frames (default all).")
@click.option("--world", is_flag=True,
              help="HTML: draw a left hand un-mirrored, in the source's frame (default: mirrored into the "
                   "right-hand convention the store keeps, labelled 'left hand (mirrored)').")
@click.option("--width", default=480, show_default=True, type=click.IntRange(64, 4096), help="PNG/GIF cell width.")
@click.option("--height", default=360, show_default=True, type=click.IntRange(64, 4096), help="PNG/GIF cell height.")
@click.option("--overwrite", is_flag=True, help="Replace an existing --out file that is not of its format.")
def show_cmd(store, split, sequence, hand, views, out, frames, world, width, height, overwrite):
    """Look at a sequence: the object and the hand of each view, side by side, contacts
    (within 2 mm) in red, per-frame MPJPE against the clean view. The page also orbits, pans
    and zooms (the camera fits every frame it holds), overlays the views on the clean hand
    and plots per-frame MPJPE and penetration depth (click to seek).

    \b
    Example:
      hoi show data/grab.zarr --sequence s1/mug_drink_1 --view clean --view perturbed/balanced --out mug.html
      hoi show data/grab.zarr --sequence s1/mug_drink_1 --view clean,perturbed/balanced --out mug.png --frames 0,10,20
    """
    view_list = _view_list(views)
    ext = out[out.rfind("."):].lower() if "." in out else ""
    if ext == ".html":
        from pipelines.viewer import build_html

        res = build_html(store, split=split, sequence=sequence, hand=hand, views=view_list, out=out,
                         frames=frames, world=world, overwrite=overwrite)
        click.echo(f"wrote {res['path']} ({res['bytes'] / 1e6:.1f} MB, {res['frames']} frames, views: "
                   f"{', '.join(res['views'])}; {res['bytes_per_frame_view'] / 1e3:.1f} KB per frame and view); "
                   f"open it in any browser, offline")
        return
    if ext not in (".png", ".gif"):
        raise click.BadParameter("FILE.html, FILE.png or FILE.gif", param_hint="--out")
    from pipelines.show import show_sequence

    if world:
        raise click.BadParameter("draws the page's hands un-mirrored; it is for FILE.html", param_hint="--world")
    res = show_sequence(store, split=split, sequence=sequence, hand=hand, views=view_list, out=out, frames=frames or None,
                        width=width, height=height, overwrite=overwrite)
    click.echo(f"wrote {res['path']} ({res['bytes'] / 1e3:.0f} KB, {res['width']}x{res['height']}, "
               f"{res['image_frames']} image frame(s))")


@cli.command("plot")
@click.argument("run", required=False, type=click.Path())
@click.option("--eval", "eval_json", default=None, type=click.Path(),
              help="A JSON file written by `hoi eval --json` (bar chart per metric) instead of a run.")
@click.option("--out", required=True, type=click.Path(),
              help="PNG to write (an existing PNG is replaced; never a link or a folder).")
@click.option("--overwrite", is_flag=True, help="Replace an existing --out file that is not a PNG.")
def plot_cmd(run, eval_json, out, overwrite):
    """Training and validation curves of RUN (from RUN/log.jsonl), or with --eval a bar chart
    of the metrics per view.

    \b
    Example:
      hoi plot runs/tiny --out curves.png
      hoi eval data/grab.zarr --json > eval.json && hoi plot --eval eval.json --out eval.png
    """
    from pipelines.plot import plot_eval, plot_run

    if bool(run) == bool(eval_json):
        raise click.UsageError("give a RUN folder or --eval FILE (one of them)")
    res = plot_eval(eval_json, out, overwrite=overwrite) if eval_json else plot_run(run, out, overwrite=overwrite)
    click.echo(f"wrote {res['path']} ({res['width']}x{res['height']})")


# --------------------------------------------------------------------------- inspect / validate


@cli.command("inspect")
@click.argument("store", type=click.Path())
@click.option("--sequences", "sequences", is_flag=True,
              help="List each split's sequence-hands instead: name, hand, frames, clips, subject, object, intent "
                   "(the names hoi show --sequence takes).")
@click.option("--json", "as_json", is_flag=True, help="Print JSON (with --sequences: a list, one object per "
                                                      "sequence-hand, with its split).")
def inspect_cmd(store, sequences, as_json):
    """Describe STORE: splits, frames, clips, windows, objects, views (what made each), sizes,
    parameters; with --sequences, the sequence-hands of every split.

    \b
    Example:
      hoi inspect data/grab.zarr
      hoi inspect data/grab.zarr --sequences
    """
    from pipelines.inspect import format_inspect, format_sequences, inspect_store, list_sequences

    if sequences:
        rows = list_sequences(store)
        click.echo(json.dumps(rows, indent=2) if as_json else format_sequences(rows))
        return
    info = inspect_store(store)
    click.echo(json.dumps(info, indent=2, default=str) if as_json else format_inspect(info))


@cli.command("validate")
@click.argument("store", type=click.Path())
@click.option("--sample", default=64, show_default=True, type=click.IntRange(0, 100000),
              help="Frames per view whose features are recomputed by brute force.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the frame sample.")
def validate_cmd(store, sample, seed):
    """Check STORE against the schema-1 contract; exit 1 on any violation.

    Reads every chunk, checks shapes, dtypes, index ranges, proper rotations, clips and
    windows, and recomputes features on a random sample of frames by brute force.
    """
    from hoidata.validate import validate_store

    problems = validate_store(store, sample=sample, seed=seed)
    if problems:
        for p in problems:
            click.echo(f"invalid: {p}", err=True)
        raise SystemExit(1)
    click.echo(f"{store}: valid (schema 1)")


@cli.command("export")
@click.argument("store", type=click.Path())
@click.option("--split", default="test", show_default=True)
@click.option("--sequence", required=True, help="A sequences/name of the split, e.g. s1/mug_drink_1.")
@click.option("--hand", default=None, type=click.Choice(["left", "right"]),
              help="The hand, when the sequence has both in the split.")
@click.option("--view", default="clean", show_default=True,
              help="Whose hand vertices: clean, perturbed/<name> or predictions/<name>.")
@click.option("--world", is_flag=True, help="Left hands un-mirrored back to the source's frame "
                                            "(default: the store's right-hand convention).")
@click.option("--format", "fmt", default="ply", show_default=True, type=click.Choice(["ply", "obj"]),
              help="Mesh file format (PLY: binary).")
@click.option("--out", required=True, type=click.Path(),
              help="Folder to write (new, empty, or a previous hoi export with --overwrite; never a link).")
@click.option("--frames", default=None, type=CommaList(int),
              help="Comma-separated frame indices within the sequence (0-based; default all).")
@click.option("--overwrite", is_flag=True, help="Replace a previous hoi export in --out (other files are kept).")
@quiet_option()
def export_cmd(store, split, sequence, hand, view, world, fmt, out, frames, overwrite):
    """Write one sequence as per-frame meshes for MeshLab, Blender or any mesh tool:
    OUT/hand_NNNNN.<fmt> (MANO, 778 vertices) and OUT/object_NNNNN.<fmt> (the posed object),
    metres, NNNNN the frame index within the sequence; OUT/export.json records the store,
    the options and the source frame of each file.

    \b
    Example:
      hoi export data/grab.zarr --sequence s1/mug_drink_1 --format ply --out mug-meshes
      hoi export data/grab.zarr --sequence s1/mug_drink_1 --view perturbed/balanced --format obj --out mug-obj --frames 0,10,20
    Then open mug-meshes/hand_00000.ply and object_00000.ply in MeshLab (File > Import Mesh)
    or Blender (File > Import > Stanford PLY / Wavefront OBJ).
    """
    from pipelines.export import export_sequence

    res = export_sequence(store, split=split, sequence=sequence, hand=hand, view=view, world=world, fmt=fmt,
                          out=out, frames=frames or None, overwrite=overwrite)
    where = ", world frame" if world else ""
    click.echo(f"wrote {res['frame_count']} frames of {res['sequence']} ({res['hand']} hand, view {res['view']}"
               f"{where}) as {res['format']} to {res['path']}")


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    cli.main(args=argv, prog_name="hoi")


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])
