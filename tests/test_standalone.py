"""The repository stands alone: no tracked file points outside it (issue 16).

Every git-tracked text file (``git ls-files``; not ``tests/data``, not binary files) is scanned
for

* references to files outside the repository: the old design folder of a parent checkout, a
  relative path that climbs above the repository root, an absolute path of a particular machine
  (JSON records are exempt: a benchmark's ``machine_info`` names where its libraries were
  installed);
* section tags of an outside specification (a capital letter, a dot and a number; the names of
  the old specification documents followed by a section; "spec section"), and results or
  decisions labelled by a numbered session or period of work.

What is fine, and not flagged: the paper's "Fig. 4", "Eq. 2" or "section 3.1", this package's
own equation tags "E1" .. "E23" and its "docs/algorithm.md, section 6.2", version numbers
("1.27") and a module constant named ``SEED``.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path, PurePosixPath

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]

SKIPPED_FOLDERS = ("tests/data/",)  # reference data written by the public MATLAB code
# This file spells out what it flags in its examples (the last two tests), so it is not scanned.
THIS_FILE = "tests/test_standalone.py"

# Files whose owners have not cleaned them yet. TEMPORARY: empty this set once they are fixed
# (each entry is reported by the test below when it no longer has a hit, so none lingers).
TEMPORARY_ALLOWED_FILES = frozenset({})

# (path, exact text of the line) pairs that match a pattern and are legitimate; none so far.
ALLOWED_LINES: frozenset[tuple[str, str]] = frozenset()

# Patterns checked in every scanned file: (what it finds, compiled pattern).
OUTSIDE_PATTERNS = (
    # a parent checkout's shared folder and the old design documents in it
    ("reference to a parent checkout", re.compile(r"\.\./+shared\b")),
    ("reference to the old design folder", re.compile(r"\bshared[/\\]design\b")),
    # a capital A-I, a dot and a number, not inside a longer word or number: not "Fig. 4"
    # (a space), not "E19" (no dot), not "1.27" or "v2.1" (a digit or lower-case letter first)
    ("outside-spec section tag", re.compile(r"(?<![\w.])[A-I]\.\d+\b")),
    (
        "outside-spec document",
        re.compile(r"\b(?:SEED|DESIGN|SPEC)(?:\.md\b|\s+(?:sections?\s+)?(?:\d|Fig|Eq|§))"),
    ),
    ("outside-spec document", re.compile(r"\bARCHITECTURE\b")),
    ("outside-spec section", re.compile(r"\bspec(?:ification)?'?s?\s+(?:sections?|§)", re.I)),
    ("outside-spec section sign", re.compile(r"§")),
    ("session or period numbering", re.compile(r"\b(?:sessions?|periods?)[ _-]?\d", re.I)),
)

# Absolute paths of a machine: checked in every scanned file but JSON records.
ABSOLUTE_PATH = re.compile(r"(?<![\w.~/-])/(?:work|tmp|home|Users|mnt|root|scratch)/")

# A relative path that starts with ../ (checked against the repository root).
RELATIVE_UP = re.compile(r"(?<![\w./-])((?:\.\./)+[\w.-]*)")


def tracked_files() -> list[str]:
    """The repository's tracked files, or a skip where git or the checkout is missing."""
    try:
        listing = subprocess.run(
            ["git", "ls-files", "-z"],
            cwd=REPOSITORY,
            capture_output=True,
            check=False,
            timeout=60,
        )
    except (OSError, subprocess.SubprocessError) as error:
        pytest.skip(f"git is not available: {error}")
    if listing.returncode != 0:
        pytest.skip(f"not a git checkout: {listing.stderr.decode(errors='replace').strip()}")
    return sorted(name for name in listing.stdout.decode().split("\0") if name)


def text_of(path: Path) -> str | None:
    """The file's text, or None for a binary file (a NUL byte or not UTF-8) or a missing one."""
    try:
        data = path.read_bytes()
    except (FileNotFoundError, IsADirectoryError):
        return None  # deleted in the work tree but not yet in the index, or a submodule
    if b"\0" in data:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def escapes_repository(name: str, relative: str) -> bool:
    """Whether ``relative``, read from the folder of tracked file ``name``, leaves the root."""
    depth = len(PurePosixPath(name).parent.parts)
    for part in PurePosixPath(relative).parts:
        if part == "..":
            depth -= 1
            if depth < 0:
                return True
        elif part != ".":
            depth += 1
    return False


def line_hits(name: str, line: str) -> list[str]:
    """What is wrong with one line of tracked file ``name`` (empty when nothing is)."""
    found = [what for what, pattern in OUTSIDE_PATTERNS if pattern.search(line)]
    if not name.endswith(".json") and ABSOLUTE_PATH.search(line):
        found.append("absolute path of a machine")
    if any(escapes_repository(name, match) for match in RELATIVE_UP.findall(line)):
        found.append("relative path outside the repository")
    return found


def scan() -> dict[str, list[str]]:
    """Every hit of every scanned file, as ``{path: ["path:line: what: text", ...]}``."""
    hits: dict[str, list[str]] = {}
    for name in tracked_files():
        if name == THIS_FILE or name.startswith(SKIPPED_FOLDERS):
            continue
        text = text_of(REPOSITORY / name)
        if text is None:
            continue
        for number, line in enumerate(text.splitlines(), start=1):
            if (name, line) in ALLOWED_LINES:
                continue
            for what in line_hits(name, line):
                hits.setdefault(name, []).append(f"{name}:{number}: {what}: {line.strip()[:160]}")
    return hits


@pytest.fixture(scope="module")
def hits() -> dict[str, list[str]]:
    return scan()


def test_no_tracked_file_points_outside_the_repository(hits) -> None:
    failing = [
        hit for name, found in hits.items() if name not in TEMPORARY_ALLOWED_FILES for hit in found
    ]
    assert not failing, "references outside the repository:\n" + "\n".join(failing)


def test_the_temporary_allow_list_has_no_clean_files(hits) -> None:
    clean = sorted(name for name in TEMPORARY_ALLOWED_FILES if name not in hits)
    assert not clean, "clean now; remove from TEMPORARY_ALLOWED_FILES: " + ", ".join(clean)


@pytest.mark.parametrize(
    "line",
    [
        "as in the paper's Fig. 4 and Eq. 2 (its section 3.1)",
        "(E19) and E12-E15, see docs/algorithm.md, section 6.2",
        "numpy 1.27 and scipy 1.11.4, version v2.1",
        "SEED = 0; play(seed=SEED); TUNING_SEEDS = (100, 101)",
        "[the algorithm](../algorithm.md)",
        "a period of 6 cells; for period in range(3)",
        "PYTHONHASHSEED=0",
    ],
)
def test_legitimate_text_is_not_flagged(line: str) -> None:
    assert line_hits("docs/api/index.md", line) == []


@pytest.mark.parametrize(
    "line",
    [
        "the rule of F.2 with several foragers",
        "(E19, E.2)",
        "tags H.15: and section C.2.",
        "the paper (SEED 3.1)",
        "(SEED Fig. 3d)",
        "(ARCHITECTURE section 6)",
        "see the spec section on growth",
        # built from parts, so that a plain grep of the repository for such paths finds none
        "see ../../" + "shared/notes.md",
        "docs in shared" + "/design/algo.md",
        "written to /work/out/run.json",
        "session 2: 12.6 ms",
        "RESULTS_DIR --with SESSION2_DIR",
        "[notes](../../../notes.md)",
    ],
)
def test_outside_references_are_flagged(line: str) -> None:
    assert line_hits("docs/api/index.md", line)
