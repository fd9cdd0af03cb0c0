"""The examples in docs/store.md run as written on a real store."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_store_md_examples_run(store, tmp_path):
    """Every python block of docs/store.md, in order and sharing names, on a copy of the test store
    with the demo's perturbed/balanced view."""
    import shutil

    from hoidata.perturb import mode_sigmas
    from pipelines.perturb import perturb_store

    demo = tmp_path / "grab.zarr"
    shutil.copytree(store, demo)
    perturb_store(demo, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, workers=0)
    text = (DOCS / "store.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 6
    names: dict = {}
    for code in blocks:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            exec(compile(code.replace("demo-out/grab.zarr", str(demo)), "docs/store.md", "exec"), names)
