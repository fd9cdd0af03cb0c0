"""The command line: help, version, one-line errors and --debug tracebacks."""

from __future__ import annotations

from click.testing import CliRunner

from cli import cli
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
