"""README.md runs as written: every code block is ```python or ```sh; in a fresh copy of the repository (its
tracked files, with the real captures linked at ../shared/data from $LFTORCH_DATA or ../shared/data) every
```python block runs in order in one namespace, then every ```sh block in order as one bash script (from the Quick
start only ``lftorch demo``: the rest installs the package and runs this suite); every file a ```sh block names in
the repository exists, and in ../shared/data too where the captures are at hand (the blocks that read them skip,
saying why, where they are not: a fresh clone on its own passes)."""

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from data_paths import DATA, REASON

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCK = re.compile(r"^```(\w*)\n(.*?)^```$", re.MULTILINE | re.DOTALL)
SECTION = re.compile(r"^## (.+)$", re.MULTILINE)
# arguments that name shipped or shared files (outputs, and inputs an earlier block writes under demo-out/, are
# not checked here: the slow test runs them)
SHIPPED = re.compile(r"^(\.\./shared/|configs/|examples/|export/|docs/|lftorch/|tests/)\S*[^/]$")
# Quick start commands not run: installing the package (the test runs in its environment) and the test suite
NOT_RUN = ("pip install ", "python -m pytest")


def _blocks(language: str | None = None) -> list[tuple[str, str, str]]:
    """``(section, language, code)`` of every fenced block, in order (``language`` '' for a bare fence)."""
    found = []
    for match in BLOCK.finditer(README):
        headings = SECTION.findall(README, 0, match.start())
        if language is None or match.group(1) == language:
            found.append((headings[-1] if headings else "", match.group(1), match.group(2)))
    return found


def _sh_script() -> str:
    """Every ```sh block as one bash script: one command a line (``a && b`` split, so that ``set -e`` stops at
    ``a``), the Quick start's installs and test run left out."""
    lines = ["set -e -o pipefail",
             "trap 'echo \"README command failed (exit status $?): $BASH_COMMAND\" >&2' ERR"]
    for k, (section, _, code) in enumerate(_blocks("sh")):
        lines.append(f"# --- README sh block {k} ({section})")
        for line in code.splitlines():
            commands = line.split(" && ")
            lines += [c for c in commands if not (section == "Quick start" and c.startswith(NOT_RUN))]
    return "\n".join(lines) + "\n"


def _fresh_copy(tmp_path: Path) -> Path:
    """The working tree's tracked files copied to ``tmp_path/repo``, with ``tmp_path/shared/data`` linking to the
    captures: what a fresh clone sees, so that running the README never writes into the working tree."""
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    copy = tmp_path / "repo"
    for name in filter(None, listed.decode("utf-8", "surrogateescape").split("\0")):
        source = ROOT / name
        if not os.path.lexists(source):  # deleted in the working tree, not yet committed
            continue
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, copy / name, follow_symlinks=False)
    (tmp_path / "shared").mkdir()
    (tmp_path / "shared" / "data").symlink_to(DATA.resolve(), target_is_directory=True)
    return copy


def test_readme_blocks_are_python_or_sh():
    assert len(_blocks("python")) >= 3 and len(_blocks("sh")) >= 3
    others = [(section, language) for section, language, _ in _blocks() if language not in ("python", "sh")]
    assert not others, f"README blocks that no test runs (section, language): {others}"


def test_sh_script_keeps_only_lftorch_demo_from_the_quick_start():
    quick = [code for section, _, code in _blocks("sh") if section == "Quick start"]
    assert len(quick) == 1 and "lftorch demo" in quick[0]
    script = _sh_script()
    assert "\nlftorch demo\n" in script and "pip install" not in script and "pytest" not in script


@pytest.mark.slow
@pytest.mark.skipif(not DATA.is_dir(), reason=REASON)
def test_readme_blocks_run_in_order_in_a_fresh_copy(tmp_path):
    copy = _fresh_copy(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(copy),  # the copy's lftorch, not the editable install's
           "PATH": os.pathsep.join([os.path.dirname(sys.executable), os.environ.get("PATH", "")])}
    python = tmp_path / "readme_blocks.py"
    python.write_text("\n".join(f"# --- README python block {k} ({section})\n{code}"
                                for k, (section, _, code) in enumerate(_blocks("python"))), encoding="utf-8")
    proc = subprocess.run([sys.executable, str(python)], cwd=copy, env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, f"README python blocks failed:\n{proc.stderr[-4000:]}"
    sh = tmp_path / "readme_blocks.sh"
    sh.write_text(_sh_script(), encoding="utf-8")
    proc = subprocess.run(["bash", str(sh)], cwd=copy, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"README sh blocks failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"


def test_sh_blocks_name_files_that_exist():
    named = []
    for _, _, code in _blocks("sh"):
        for line in code.replace("\\\n", " ").splitlines():  # continuation lines are one command
            words = shlex.split(line.split("  #")[0].replace(" && ", " "), comments=True)
            named += [w for w in words if SHIPPED.match(w)]
    assert named, "no shipped file named in the sh blocks"
    shared = "../shared/data/"
    missing = [w for w in named if not (DATA / w[len(shared):] if w.startswith(shared) else ROOT / w).exists()
               and (DATA.is_dir() or not w.startswith(shared))]
    assert not missing, f"README sh blocks name files that do not exist: {missing}"
