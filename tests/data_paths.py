"""Where the tests find the real captures: one place for every test file.

``$LFTORCH_DATA`` if set, else ``../shared/data`` beside the repository (see the README's "Real captures"). A test
that needs a capture skips, saying where it looked, when that folder is absent, so a fresh clone on its own passes.
"""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ["LFTORCH_DATA"]).resolve() if os.environ.get("LFTORCH_DATA") else ROOT.parent / "shared" / "data"
HCI_ROOT = DATA / "hci"
HCI = HCI_ROOT / "antinous"
LYTRO = DATA / "lytro" / "IMG_0001"
CALINFO = LYTRO / "CalInfo.json"
REASON = f"the real captures are not at {DATA} (set LFTORCH_DATA, or put them at ../shared/data: see the README)"


def needs(path: Path) -> pytest.MarkDecorator:
    """Skip unless ``path`` (a capture's folder or file) exists, saying where the data were looked for."""
    return pytest.mark.skipif(not path.exists(), reason=REASON)
