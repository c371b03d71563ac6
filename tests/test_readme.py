"""README.md runs as written: every ```python block in order, from the repository root, in one namespace; every
file a ```sh block names in the repository or ../shared exists."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```$", re.MULTILINE | re.DOTALL)
# arguments that name shipped or shared files (outputs and placeholders such as in/ or moved.exr are not checked)
SHIPPED = re.compile(r"^(\.\./shared/|configs/|examples/|export/|docs/|lftorch/|tests/)\S*[^/]$")


def _blocks(language: str) -> list[str]:
    return [code for lang, code in BLOCK.findall(README) if lang == language]


def test_readme_has_blocks_of_both_kinds():
    assert len(_blocks("python")) >= 3 and len(_blocks("sh")) >= 3


@pytest.mark.slow
def test_python_blocks_run_in_order_from_the_root(tmp_path):
    script = tmp_path / "readme_blocks.py"
    parts = [f"# --- README python block {k}\n{code}" for k, code in enumerate(_blocks("python"))]
    script.write_text("\n".join(parts), encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0, proc.stderr[-4000:]


def test_sh_blocks_name_files_that_exist():
    named = []
    for code in _blocks("sh"):
        for line in code.splitlines():
            words = shlex.split(line.split("  #")[0].replace(" && ", " "), comments=True)
            named += [w for w in words if SHIPPED.match(w)]
    assert named, "no shipped file named in the sh blocks"
    missing = [w for w in named if not (ROOT / w).exists()]
    assert not missing, f"README sh blocks name files that do not exist: {missing}"
