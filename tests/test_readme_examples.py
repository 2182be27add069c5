"""The Python examples of the README and of docs/usage.md run as written, outside the repository
(as an installed user)."""

import pathlib
import re
import subprocess
import sys
import tempfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = {name: ROOT / name for name in ("README.md", "docs/usage.md")}
BLOCKS = {
    name: re.findall(r"```python\n(.*?)```", path.read_text(encoding="utf-8"), flags=re.S)
    for name, path in PAGES.items()
}
EXAMPLES = [(name, i) for name, blocks in BLOCKS.items() for i in range(len(blocks))]


def test_the_pages_have_python_examples():
    assert len(BLOCKS["README.md"]) >= 1 and len(BLOCKS["docs/usage.md"]) >= 2


@pytest.mark.parametrize("page, index", EXAMPLES, ids=[f"{name}-{i}" for name, i in EXAMPLES])
def test_example_runs(page, index):
    with tempfile.TemporaryDirectory() as cwd:
        result = subprocess.run(
            [sys.executable, "-c", BLOCKS[page][index]], capture_output=True, text=True, cwd=cwd, timeout=300
        )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "pybullet build time" not in result.stdout + result.stderr
