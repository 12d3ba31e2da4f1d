"""Every tracked text file is free of the paths of the machine the runs were made on and of
work-log wording: the repository says what the code does and where its results are, relative
to its root, not when or during whose work they were made."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_SLASH = "/"
MACHINE_PATH = re.compile(
    r"(?<![\w.~-])" + _SLASH + r"(?:work|tmp|root|home)" + _SLASH, re.IGNORECASE
)
WORK_LOG = re.compile(
    r"\b(?:"
    + "|".join(
        [
            "sit" + r"tings?",  # a period of someone's work
            "this " + "session",
            "this " + "morning",
            "paused " + r"(?:while|with|for)",
            "the " + r"issue'?s\b",  # a tracker the repository does not have
            "iss" + r"ue\s+#?\d+",
            "when the " + "issue was",
        ]
    )
    + r")",
    re.IGNORECASE,
)


def _tracked_text_files() -> list[Path]:
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    files = []
    for name in out.decode().split("\0"):
        path = ROOT / name
        if not name or not path.is_file() or path == Path(__file__).resolve():
            continue  # this file spells out the patterns it looks for
        with path.open("rb") as handle:
            if b"\0" in handle.read(8192):  # a binary file
                continue
        files.append(path)
    return files


def _offences(pattern: re.Pattern[str]) -> list[str]:
    found = []
    for path in _tracked_text_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for number, line in enumerate(text.splitlines(), start=1):
            match = pattern.search(line)
            if match:
                found.append(f"{path.relative_to(ROOT)}:{number}: {match.group(0)!r}")
    return found


def test_text_files_are_found():
    names = {p.relative_to(ROOT).as_posix() for p in _tracked_text_files()}
    assert "README.md" in names and "pyproject.toml" in names
    assert "tests/test_repository_text.py" not in names
    assert not any(name.endswith((".pt", ".png", ".gif")) for name in names)


def test_no_machine_paths():
    offences = _offences(MACHINE_PATH)
    assert not offences, "absolute machine paths (use repository-relative ones):\n" + "\n".join(
        offences
    )


def test_no_work_log_wording():
    offences = _offences(WORK_LOG)
    assert not offences, "work-log wording:\n" + "\n".join(offences)


@pytest.mark.parametrize(
    ("line", "hit"),
    [
        ("--out " + "/" + "work/t1/x", True),
        ("see " + "/" + "tmp/" + "a.json", True),
        ("runs/table1/x and results/table1", False),
        ("tmp_path / 'x'", False),
        ("https://example.org/home/page", False),
    ],
)
def test_machine_path_pattern(line, hit):
    assert bool(MACHINE_PATH.search(line)) == hit


@pytest.mark.parametrize(
    ("line", "hit"),
    [
        ("stopped by the end of a " + "sit" + "ting", True),
        ("the " + "issue's targets", True),
        ("(" + "issue 25, section 4)", True),
        ("other jobs " + "paused while measuring", True),
        ("the pyplot session's state", False),
        ("a deadlocked robot waits", False),
    ],
)
def test_work_log_pattern(line, hit):
    assert bool(WORK_LOG.search(line)) == hit
