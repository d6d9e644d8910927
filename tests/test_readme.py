"""The README's Python session runs exactly as shown, in a fresh process (OMPL seeds once
per process, so the session's numbers are those of a first plan)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from conftest import REPO

pytestmark = pytest.mark.slow


def readme_session() -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("## EFLUX from Python", 1)[1]
    (session,) = re.findall(r"```pycon\n(.*?)```", section.split("\n## ", 1)[0], re.S)
    return session


def test_the_readme_python_session_runs_as_shown(tmp_path):
    session = readme_session()
    assert session.count(">>> ") == 10
    (tmp_path / "session.txt").write_text(session, encoding="utf-8")
    result = subprocess.run([sys.executable, "-m", "doctest", "session.txt"], cwd=tmp_path,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert (tmp_path / "corridor.png").stat().st_size > 10_000
