"""ocrl.io.provenance: what every result file records about its run."""

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from ocrl.io import provenance

ROOT = Path(__file__).resolve().parent.parent


def test_provenance_records_config_versions_and_checkout():
    rec = provenance({"seed": 3})
    assert rec["config"] == {"seed": 3}
    assert rec["versions"]["ocrl"] and rec["versions"]["numpy"]
    json.dumps(rec)  # a result file can hold it as it is
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    head = subprocess.run(["git", "-C", str(ROOT), "log", "-1", "--format=%H"], capture_output=True, text=True).stdout
    assert re.fullmatch(r"[0-9a-f]{40}", rec["git_commit"]) and rec["git_commit"] == head.strip()
    # `git diff --quiet HEAD` exits 1 exactly when tracked files differ from the commit
    changed = subprocess.run(["git", "-C", str(ROOT), "diff", "--quiet", "HEAD"]).returncode == 1
    assert rec["git_dirty"] is changed
