"""The command line: help, version, one-line errors and --debug tracebacks."""

from __future__ import annotations

from click.testing import CliRunner

from cli import CommaList, cli
from hoidata import __version__


def test_help_lists_the_path():
    r = CliRunner().invoke(cli, ["--help"])
    assert r.exit_code == 0
    for cmd in ("synth", "mano", "prepare", "inspect", "validate", "perturb", "features", "baseline", "eval",
                "train", "refine", "report"):
        assert cmd in r.output
    r = CliRunner().invoke(cli, ["prepare", "grab", "--help"])
    assert "--max-distance" in r.output and "metres" in r.output and "Example" in r.output


def test_version():
    r = CliRunner().invoke(cli, ["--version"])
    assert r.exit_code == 0 and __version__ in r.output


def test_bad_input_is_one_line_and_debug_shows_the_traceback(tmp_path):
    args = ["prepare", "grab", str(tmp_path / "nope"), "--mano", str(tmp_path), "--out", str(tmp_path / "s.zarr")]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == [f"error: {tmp_path / 'nope'}: GRAB root does not exist or is not a folder"]
    r = CliRunner().invoke(cli, ["--debug"] + args)
    assert r.exit_code != 0 and r.exception is not None and type(r.exception).__name__ == "InputError"


def test_missing_store_is_one_line(tmp_path):
    r = CliRunner().invoke(cli, ["inspect", str(tmp_path / "none.zarr")])
    assert r.exit_code != 0 and len(r.output.strip().splitlines()) == 1 and "none.zarr" in r.output


# --------------------------------------------------------------------------- option names

import json  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
from collections import Counter  # noqa: E402

import click  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import zarr  # noqa: E402

#: (command, old spelling, new spelling) of every renamed option
RENAMED = [(("eval",), "--pred", "--view"), (("show",), "--views", "--view"),
           (("prepare", "grab"), "--splits", "--split-file"), (("prepare", "ho3d"), "--splits", "--split-file"),
           (("train",), "--workers", "--loader-workers")]


def _listed(help_text: str) -> set[str]:
    """The long option names --help lists (option lines are indented two spaces; wrapped
    help text is indented further)."""
    return {m.group(1) for m in re.finditer(r"^ {2}(?:-\w, )?(--[\w-]+)", help_text, re.M)}


def _commands(group=cli, path=()):
    for name, cmd in group.commands.items():
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, (*path, name))
        else:
            yield (*path, name), cmd


@pytest.mark.parametrize("cmd,old,new", RENAMED, ids=lambda x: " ".join(x) if isinstance(x, tuple) else x)
def test_renamed_option_help_lists_the_new_name_only(cmd, old, new):
    r = CliRunner().invoke(cli, [*cmd, "--help"])
    assert r.exit_code == 0, r.output
    listed = _listed(r.stdout)
    assert new in listed and old not in listed, listed
    assert f"(was {old})" in " ".join(r.stdout.split())


def test_one_name_per_concept_in_every_command():
    """The scheme of `hoi --help`'s "Option names": --workers is dask's, lists of splits are
    --splits a,b, no command lists an old spelling."""
    seen = set()
    for path, cmd in _commands():
        r = CliRunner().invoke(cli, [*path, "--help"])
        assert r.exit_code == 0, (path, r.output)
        listed = _listed(r.stdout)
        assert not listed & {"--pred", "--views"}, (path, listed)
        for p in cmd.params:
            if not isinstance(p, click.Option) or p.hidden:
                continue
            if "--workers" in p.opts:
                assert "dask" in p.help, path
                seen.add(" ".join(path))
            if "--splits" in p.opts:
                assert "Comma-separated splits" in p.help and isinstance(p.type, CommaList), path
            if "--view" in p.opts and p.multiple:
                assert "repeatable" in p.help, path
    assert {"prepare grab", "prepare ho3d", "perturb", "eval"} <= seen and "train" not in seen
    r = CliRunner().invoke(cli, ["--help"])
    assert "Option names" in r.stdout and "--loader-workers" in r.stdout and "--split-file" in r.stdout


@pytest.fixture
def recorded(monkeypatch):
    """Every command's pipeline replaced by a recorder: ``recorded[cmd]`` lists the keyword
    arguments of each call, its positional ones (``args``) and the
    :func:`hoidata.progress.set_progress` setting it ran under (``progress``). ``show`` is the
    PNG/GIF path, ``show html`` the page. The prepare recorders log "logged" (the line a command
    prints on stderr)."""
    from hoidata import progress
    import hstnet.train
    import pipelines.baseline
    import pipelines.evaluate
    import pipelines.export
    import pipelines.features
    import pipelines.perturb
    import pipelines.prepare
    import pipelines.refine
    import pipelines.report
    import pipelines.show
    import pipelines.viewer

    calls: dict[str, list] = {}

    def record(name, result):
        calls[name] = []

        def fake(*args, **kwargs):
            calls[name].append({**kwargs, "args": args, "progress": progress._enabled})
            if name.startswith("prepare"):
                progress.logger.info("logged")
            return result
        return fake

    made = {"view": "v", "splits": {}, "array": "a"}
    monkeypatch.setattr(pipelines.perturb, "perturb_store", record("perturb", made))
    monkeypatch.setattr(pipelines.features, "compute_features", record("features", {**made, "splits": []}))
    monkeypatch.setattr(pipelines.baseline, "run_baseline", record("baseline", {**made, "splits": []}))
    monkeypatch.setattr(pipelines.export, "export_sequence", record("export", dict(
        frame_count=0, sequence="s", hand="right", view="clean", format="ply", path="p")))
    monkeypatch.setattr(pipelines.show, "show_sequence", record("show", dict(
        path="p.png", bytes=0, width=1, height=1, image_frames=1)))
    monkeypatch.setattr(pipelines.viewer, "build_html", record("show html", dict(
        path="x.html", bytes=0, frames=0, views=[], bytes_per_frame_view=0)))
    monkeypatch.setattr(pipelines.refine, "refine_store", record("refine", {}))
    monkeypatch.setattr(pipelines.prepare, "prepare_grab", record("prepare grab", {"already_complete": True}))
    monkeypatch.setattr(pipelines.prepare, "prepare_ho3d", record("prepare ho3d", {"already_complete": True}))
    monkeypatch.setattr(pipelines.evaluate, "evaluate_store", record("eval", dict(
        split="test", frames_geometric=0, sampled=False, tips="mano", iv_voxels="solid", views={})))
    monkeypatch.setattr(pipelines.report, "report", record("report", {"tasks": [], "text": "t"}))
    monkeypatch.setattr(hstnet.train, "train", record("train", {"out": "r", "step": 0, "best_val_mpjpe_mm": 0.0}))
    return calls


def test_comma_lists_and_quiet_as_the_pipelines_get_them(recorded, tmp_path):
    """--splits / --subjects / --frames: stripped items ("" and no option: every one); --quiet:
    progress bars off (else on a terminal) and no log lines."""
    s = str(tmp_path / "s.zarr")
    cases = [("perturb", ["perturb", s, "--mode", "pose"]), ("features", ["features", s]),
             ("baseline", ["baseline", s, "--view", "perturbed/pose", "--method", "gaussian"])]
    for cmd, argv in cases:
        for extra, splits in (([], None), (["--splits", ""], None), (["--splits", "train, test"], ["train", "test"]),
                              (["--splits", "test"], ["test"])):
            for quiet in (False, True):
                r = CliRunner().invoke(cli, [*argv, *extra, *(["--quiet"] if quiet else [])])
                assert r.exit_code == 0, (cmd, r.output)
                kw = recorded[cmd][-1]
                assert kw["splits"] == splits and kw["progress"] is (False if quiet else None), (cmd, extra, kw)
    grab = ["prepare", "grab", str(tmp_path), "--mano", str(tmp_path), "--out", s]
    for extra, subjects in (([], ()), (["--subjects", "s1, s2"], ("s1", "s2"))):
        r = CliRunner().invoke(cli, [*grab, *extra])
        assert r.exit_code == 0 and r.stderr == "logged\n", r.output
        kw = recorded["prepare grab"][-1]
        assert kw["params"].subjects == subjects and kw["progress"] is None
    r = CliRunner().invoke(cli, [*grab, "--quiet"])
    assert r.exit_code == 0 and r.stderr == "" and recorded["prepare grab"][-1]["progress"] is False
    r = CliRunner().invoke(cli, ["prepare", "ho3d", str(tmp_path), "--mano", str(tmp_path), "--models", str(tmp_path),
                                 "--out", s])
    assert r.exit_code == 0 and r.stderr == "logged\n" and recorded["prepare ho3d"][-1]["params"].step == 1
    export = ["export", s, "--sequence", "s1/a", "--out", str(tmp_path / "m")]
    show = ["show", s, "--sequence", "s1/a", "--out", str(tmp_path / "p.png")]
    for cmd, argv in (("export", export), ("show", show)):
        for extra, frames in (([], None), (["--frames", ""], None), (["--frames", "0, 2,5"], [0, 2, 5])):
            r = CliRunner().invoke(cli, [*argv, *extra])
            assert r.exit_code == 0 and recorded[cmd][-1]["frames"] == frames, (cmd, r.output)
        n = len(recorded[cmd])
        r = CliRunner().invoke(cli, [*argv, "--frames", "1,x"])
        assert r.exit_code == 2 and len(r.stderr.splitlines()) == 1, r.output
        assert "'1,x': comma-separated integers" in r.stderr and len(recorded[cmd]) == n
    assert CommaList(int).convert([1, 2], None, None) == [1, 2]  # a converted value passes through
    with pytest.raises(TypeError):
        CommaList(float)


def test_resume_and_overwrite_exclude_each_other(recorded, tmp_path):
    s = str(tmp_path / "s.zarr")
    commands = {"prepare grab": ["prepare", "grab", str(tmp_path), "--mano", str(tmp_path), "--out", s],
                "prepare ho3d": ["prepare", "ho3d", str(tmp_path), "--mano", str(tmp_path), "--models", str(tmp_path),
                                 "--out", s],
                "perturb": ["perturb", s, "--mode", "pose"], "train": ["train", s, "--out", str(tmp_path / "r")],
                "refine": ["refine", s, "--checkpoint", str(tmp_path / "c.pt")]}
    for cmd, argv in commands.items():
        r = CliRunner().invoke(cli, [*argv, "--resume", "--overwrite", "--quiet"])
        assert r.exit_code == 2, (cmd, r.output)
        assert r.stderr.splitlines() == [f"error: hoi {cmd}: --resume and --overwrite exclude each other "
                                         f"(see 'hoi {cmd} --help')"], (cmd, r.stderr)
        assert recorded[cmd] == [], cmd  # nothing ran


def _renamed_cases(tmp_path):
    """(command, old, new, the rest of the command line, value given, how to read what reached
    the pipeline from its keyword arguments, what that should be)."""
    grab_splits = tmp_path / "grab-splits.json"
    grab_splits.write_text(json.dumps({"train": ["mug", "apple"], "test": ["camera"]}))
    ho3d_splits = tmp_path / "ho3d-splits.json"
    ho3d_splits.write_text(json.dumps({"train": ["ABF10"], "test": ["SM2"]}))
    s = str(tmp_path / "s.zarr")
    return [
        ("eval", "--pred", "--view", ["eval", s, "--json", "--quiet"], "perturbed/balanced",
         lambda kw: kw["views"], ["perturbed/balanced"]),
        ("show", "--views", "--view", ["show", s, "--sequence", "s1/mug_drink_1", "--out", str(tmp_path / "p.html")],
         "clean,perturbed/balanced", lambda kw: kw["views"], ["clean", "perturbed/balanced"]),
        ("prepare grab", "--splits", "--split-file", ["prepare", "grab", str(tmp_path), "--mano", str(tmp_path),
                                                      "--out", s, "--quiet"], str(grab_splits),
         lambda kw: dict(kw["params"].splits), {"train": ["mug", "apple"], "test": ["camera"]}),
        ("prepare ho3d", "--splits", "--split-file", ["prepare", "ho3d", str(tmp_path), "--mano", str(tmp_path),
                                                      "--models", str(tmp_path), "--out", s, "--quiet"],
         str(ho3d_splits), lambda kw: dict(kw["params"].splits), {"train": ["ABF10"], "test": ["SM2"]}),
        ("train", "--workers", "--loader-workers", ["train", s, "--out", str(tmp_path / "run"), "--quiet"], "3",
         lambda kw: kw["args"][0].workers, 3),
    ]


def test_old_spellings_work_warn_once_and_exclude_the_new(recorded, tmp_path):
    for cmd, old, new, argv, value, got, want in _renamed_cases(tmp_path):
        calls = recorded["show html" if cmd == "show" else cmd]
        runner = CliRunner()
        r = runner.invoke(cli, [*argv, new, value])
        assert r.exit_code == 0, (cmd, r.output)
        assert "warning" not in r.stderr, (cmd, r.stderr)
        assert got(calls[-1]) == want, cmd
        n = len(calls)
        r = runner.invoke(cli, [*argv, old, value])
        assert r.exit_code == 0, (cmd, r.output)
        assert r.stderr.splitlines() == [f"warning: hoi {cmd}: {old} is now {new} (the old name goes in the next "
                                         "release)"], (cmd, r.stderr)
        assert len(calls) == n + 1 and got(calls[-1]) == want, cmd
        r = runner.invoke(cli, [*argv, old, value, new, value])
        assert r.exit_code == 2, (cmd, r.output)
        assert r.stderr.splitlines() == [f"error: hoi {cmd}: {old} and {new} are one option ({old} is its old "
                                         f"name): give {new} only (see 'hoi {cmd} --help')"], (cmd, r.stderr)
        assert len(calls) == n + 1, cmd  # nothing ran


def test_view_is_repeatable_and_takes_comma_lists(recorded, tmp_path):
    s = str(tmp_path / "s.zarr")
    show = ["show", s, "--sequence", "s1/mug_drink_1", "--out", str(tmp_path / "p.html")]
    r = CliRunner().invoke(cli, [*show, "--view", "clean", "--view", "perturbed/balanced,predictions/hst"])
    assert r.exit_code == 0, r.output
    kw = recorded["show html"][-1]
    assert kw["views"] == ["clean", "perturbed/balanced", "predictions/hst"] and kw["hand"] is None
    r = CliRunner().invoke(cli, show)  # the default view
    assert r.exit_code == 0 and recorded["show html"][-1]["views"] == ["clean"], r.output
    r = CliRunner().invoke(cli, [*show, "--hand", "left"])
    assert r.exit_code == 0 and recorded["show html"][-1]["hand"] == "left", r.output
    r = CliRunner().invoke(cli, [*show, "--hand", "both"])
    assert r.exit_code == 2 and len(r.stderr.splitlines()) == 1 and "--hand" in r.stderr
    r = CliRunner().invoke(cli, ["eval", s, "--json", "--quiet", "--view", "perturbed/balanced",
                                 "--view", "predictions/a,predictions/b"])
    assert r.exit_code == 0, r.output
    assert recorded["eval"][-1]["views"] == ["perturbed/balanced", "predictions/a", "predictions/b"]
    r = CliRunner().invoke(cli, ["eval", s, "--json", "--quiet"])  # no --view: every view of the split
    assert r.exit_code == 0 and recorded["eval"][-1]["views"] is None, r.output
    n = len(recorded["eval"])
    r = CliRunner().invoke(cli, ["eval", s, "--quiet", "--view", "perturbed/balanced,"])
    assert r.exit_code == 2 and "empty view name" in r.stderr and len(r.stderr.splitlines()) == 1, r.output
    assert len(recorded["eval"]) == n


def test_report_takes_the_papers_joint_set_unless_told(recorded, tmp_path):
    s = str(tmp_path / "s.zarr")
    r = CliRunner().invoke(cli, ["report", s, "--quiet"])
    assert r.exit_code == 0 and recorded["report"][-1]["tips"] == "none", r.output
    r = CliRunner().invoke(cli, ["report", s, "--quiet", "--tips", "mano"])
    assert r.exit_code == 0 and recorded["report"][-1]["tips"] == "mano", r.output
    r = CliRunner().invoke(cli, ["eval", s, "--quiet", "--json"])
    assert r.exit_code == 0 and recorded["eval"][-1]["tips"] == "mano", r.output


def test_old_spelling_through_the_real_command(store):
    r = CliRunner().invoke(cli, ["eval", str(store), "--pred", "perturbed/nope", "--quiet"])
    assert r.exit_code != 0
    assert r.stderr.splitlines() == [
        "warning: hoi eval: --pred is now --view (the old name goes in the next release)",
        f"error: {store}: view 'perturbed/nope': does not exist in split 'test' (views: clean)"], r.stderr


def test_show_hand_and_old_views_through_the_real_command(store, tmp_path):
    g = zarr.open_group(str(store), mode="r")
    names, hands = ([str(x) for x in g[f"test/sequences/{k}"][:]] for k in ("name", "hand"))
    left = next(n for n, h in zip(names, hands) if h == "left" and names.count(n) == 1)
    out = tmp_path / "left.html"
    r = CliRunner().invoke(cli, ["show", str(store), "--sequence", left, "--hand", "left", "--views", "clean",
                                 "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert r.stderr.splitlines() == ["warning: hoi show: --views is now --view (the old name goes in the next "
                                     "release)"] and out.is_file()
    r = CliRunner().invoke(cli, ["show", str(store), "--sequence", left, "--hand", "right", "--out", str(out)])
    assert r.exit_code != 0 and len(r.stderr.splitlines()) == 1, r.output
    assert "no right hand" in r.stderr and left in r.stderr


# --------------------------------------------------------------------------- inspect


def _zarr_sequences(path):
    """Every sequence-hand of a store from plain zarr reads: frames by np.bincount of
    frame/sequence, clips counted one by one (each clip's frames all of one row)."""
    g = zarr.open_group(str(path), mode="r")
    splits = [s for s in ("train", "val", "test", "evaluation") if s in g]
    assert set(splits) == set(g.group_keys()) - {"objects"}
    rows = []
    for s in splits:
        sg = g[s]
        t = {k: [str(x) for x in sg[f"sequences/{k}"][:]] for k in ("name", "hand", "subject", "object_name",
                                                                  "intent")}
        fs = np.asarray(sg["frame/sequence"][:])
        frames = np.bincount(fs, minlength=len(t["name"]))
        clips = Counter()
        for a, n in zip(sg["clips/start"][:], sg["clips/length"][:]):
            row = set(fs[int(a):int(a + n)].tolist())
            assert len(row) == 1
            clips[row.pop()] += 1
        rows += [{"split": s, "name": t["name"][i], "hand": t["hand"][i], "frames": int(frames[i]),
                  "clips": clips[i], "subject": t["subject"][i], "object": t["object_name"][i],
                  "intent": t["intent"][i]} for i in range(len(t["name"]))]
    return rows


def test_inspect_sequences_against_zarr(store):
    want = _zarr_sequences(store)
    assert {r["hand"] for r in want} == {"right", "left"} and len(want) > 5
    r = CliRunner().invoke(cli, ["inspect", str(store), "--sequences", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout) == want
    r = CliRunner().invoke(cli, ["inspect", str(store), "--sequences"])
    assert r.exit_code == 0, r.output
    got, split = [], None
    for line in r.stdout.splitlines():
        if not line.startswith(" "):
            split, rest = line.split(": ", 1)
            mine = [w for w in want if w["split"] == split]
            assert rest == (f"{len(mine)} sequence-hand(s), {sum(w['frames'] for w in mine)} frames, "
                            f"{sum(w['clips'] for w in mine)} clips")
        elif line.split()[0] != "name":  # not the column header
            name, hand, frames, clips, subject, obj, intent = line.split()
            got.append({"split": split, "name": name, "hand": hand, "frames": int(frames), "clips": int(clips),
                        "subject": subject, "object": obj, "intent": intent})
    assert got == want


def test_inspect_sequences_of_a_split_without_ground_truth(ho3d_eval_store):
    want = _zarr_sequences(ho3d_eval_store)
    assert any(w["split"] == "evaluation" and w["frames"] for w in want)
    r = CliRunner().invoke(cli, ["inspect", str(ho3d_eval_store), "--sequences", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout) == want


def test_inspect_says_what_made_each_view(store, tmp_path):
    s = tmp_path / "s.zarr"
    shutil.copytree(store, s)
    runner = CliRunner()
    r = runner.invoke(cli, ["perturb", str(s), "--mode", "balanced", "--sigma-trans", "0.02", "--splits", "test",
                            "--workers", "0", "--quiet"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(cli, ["baseline", str(s), "--view", "perturbed/balanced", "--method", "savgol",
                            "--window", "7", "--splits", "test", "--quiet"])
    assert r.exit_code == 0, r.output
    g = zarr.open_group(str(s), mode="r+")
    # a refined view's attrs as hoi refine records them (pipelines/refine.py), without its arrays
    made = {"kind": "prediction", "made_by": "hoi refine", "checkpoint": "runs/tiny/best.pt",
            "checkpoint_sha256": "0" * 64, "input_view": "perturbed/balanced", "stride": 15, "window": 30,
            "model": "hstnet", "model_config": {"d_model": 8}, "stage": "coarse (network output, blended windows)",
            "complete": True}
    g["test"].require_group("predictions/tiny-coarse").attrs.update(made)
    sig = dict(g["test/perturbed/balanced"].attrs)["sigmas"]
    assert sig == {"trans": 0.02, "rot": 0.05, "pose": 0.3}
    r = runner.invoke(cli, ["inspect", str(s)])
    assert r.exit_code == 0, r.output
    lines = {ln.split(":", 1)[0].strip(): ln.split(":", 1)[1].strip() for ln in r.stdout.splitlines()
             if ln.startswith("      view ")}
    assert lines["view perturbed/balanced"] == "mode balanced, trans 0.02 m, rot 0.05 rad, pose 0.3, seed 0"
    assert lines["view predictions/savgol"] == ("method savgol (window 7, polyorder 2, world frame), "
                                                "input perturbed/balanced")
    assert lines["view predictions/tiny-coarse"] == ("model hstnet (coarse), input perturbed/balanced, "
                                                     "checkpoint runs/tiny/best.pt")
    info = json.loads(runner.invoke(cli, ["inspect", str(s), "--json"]).stdout)
    views = info["splits"]["test"]["views"]
    assert views["perturbed/balanced"]["sigmas"] == sig
    assert views["predictions/savgol"]["method"] == "savgol"
    assert views["predictions/savgol"]["input_view"] == "perturbed/balanced"
    assert views["predictions/tiny-coarse"]["checkpoint"] == "runs/tiny/best.pt"
    assert "view perturbed" not in r.stdout.split("  val ")[0]  # only test got the views
