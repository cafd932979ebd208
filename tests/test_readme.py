"""The README as a user reads it on a fresh clone: every repository path it names is in git, and
every Python block runs as shown."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
# Paths under the tracked top-level folders (generated ones such as runs/ or sweeps/<name> are not).
_PATH = re.compile(r"(?<![\w/.-])((?:configs|distributed_irl|docs|scripts|tests|cluster|data/ucy|\.ci)/[\w./-]*)")


def _tracked() -> set[str]:
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    folders = {str(parent) for name in files for parent in Path(name).parents}
    return set(files) | folders


def test_every_path_the_readme_names_is_in_git() -> None:
    named = {match.rstrip(".").rstrip("/") for match in _PATH.findall(README)}
    named = {
        name for name in named if not re.search(r"-v\d+$", name)
    }  # gymnasium ids, e.g. distributed_irl/CrowdNav-v0
    assert len(named) > 20  # the pattern does find the README's paths
    missing = sorted(named - _tracked())
    assert not missing, f"README.md names paths that a fresh clone lacks: {missing}"


@pytest.mark.parametrize("block", re.findall(r"```python\n(.*?)```", README, flags=re.S))
def test_python_block_runs(block: str) -> None:
    exec(compile(block, "README.md", "exec"), {})
