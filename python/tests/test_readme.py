"""The README's Python example runs as written."""

import re
import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_readme_python_example(tmp_path, monkeypatch):
    text = (REPO / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "the README has a Python example"
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})
    assert os.listdir(tmp_path)
