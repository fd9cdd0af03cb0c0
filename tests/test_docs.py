"""The examples in docs/store.md run as written on a real store."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_store_md_examples_run(store):
    text = (DOCS / "store.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 2
    for code in blocks:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            exec(compile(code.replace("demo-out/grab.zarr", str(store)), "docs/store.md", "exec"), {})
