"""Tidy results on disk: ``results.csv`` (one row per seed x agent x checkpoint), ``manifest.json``.

A results directory holds exactly these two files (and any figures drawn from them):

``results.csv``
    One header line, then one line per row. The columns are the union of the rows' keys in the
    order first seen, so the runner's ``experiment, condition, seed`` lead. A missing value and
    ``None`` are written as an empty field (and an empty string reads back as ``None``).
``manifest.json``
    What produced the rows: ``experiment``, ``config``, the command line, start and finish
    timestamps (UTC, ISO 8601) and wall time, Python and platform, package versions, the code
    (``source``: mlmdp-marl's version, how it is installed, a digest of its files, and the git
    revision it was built from where that is known; also ``git_revision``), plus ``columns``
    (name and type of each CSV column, so :func:`read_results` gives back ints, floats, bools
    and strs as written) and ``n_rows``.

Both files are written atomically (a temporary file in the same folder, flushed, fsynced and
renamed over the target), the manifest last, so a directory with a manifest has complete results.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import importlib
import importlib.metadata
import json
import numbers
import os
import platform
import subprocess
import sys
import time
import uuid
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MANIFEST_FILE",
    "RESULTS_FILE",
    "SCHEMA",
    "environment_info",
    "make_manifest",
    "source_info",
    "read_results",
    "to_json_value",
    "write_results",
]

RESULTS_FILE = "results.csv"
MANIFEST_FILE = "manifest.json"
SCHEMA = "mlmdp-marl/results-v1"

# Distribution name -> importable module, for the versions recorded in every manifest.
_PACKAGES = {
    "numpy": "numpy",
    "scipy": "scipy",
    "pettingzoo": "pettingzoo",
    "gymnasium": "gymnasium",
    "scikit-learn": "sklearn",
    "mlmdp-marl": "mlmdp_marl",
}
_OPTIONAL_PACKAGES = ("matplotlib", "tqdm", "joblib", "threadpoolctl", "ray")


def write_results(
    out_dir: str | os.PathLike, rows: Iterable[Mapping[str, Any]], manifest: Mapping
) -> Path:
    """Write ``results.csv`` and ``manifest.json`` into ``out_dir`` (created if missing).

    Args:
        out_dir: the results directory.
        rows: tidy rows; values are None, bool, int, float, str or numpy scalars.
        manifest: at least ``{"experiment": name}``; usually :func:`make_manifest`'s result.
            Keys of :func:`environment_info` that it lacks are filled in; ``schema``, ``columns``
            and ``n_rows`` are set here.

    Returns:
        ``out_dir`` as a Path.

    Raises:
        TypeError: a row is not a mapping, a value is not a scalar, the manifest is not a mapping
            or holds values that are not JSON.
        ValueError: the manifest has no ``experiment``.
    """
    if not isinstance(manifest, Mapping):
        raise TypeError(f"manifest must be a mapping; got {type(manifest).__name__}")
    experiment = manifest.get("experiment")
    if not isinstance(experiment, str) or not experiment:
        raise ValueError(f"manifest['experiment'] must name the experiment; got {experiment!r}")
    rows = [_check_row(row, index) for index, row in enumerate(rows)]
    columns = _columns(rows)
    types = {name: _column_type(rows, name) for name in columns}

    full_manifest = dict(manifest)
    for key, value in environment_info().items():
        full_manifest.setdefault(key, value)
    full_manifest["schema"] = SCHEMA
    full_manifest["columns"] = [{"name": name, "type": types[name]} for name in columns]
    full_manifest["n_rows"] = len(rows)
    manifest_text = _dumps(full_manifest)  # fail before touching the directory

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with _atomic_writer(out_dir / RESULTS_FILE) as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_format_cell(row.get(name)) for name in columns])
    with _atomic_writer(out_dir / MANIFEST_FILE) as handle:
        handle.write(manifest_text)
    return out_dir


def read_results(out_dir: str | os.PathLike) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Read a directory written by :func:`write_results`.

    Returns:
        ``(rows, manifest)``: rows as dicts with the column types recorded in the manifest
        (a missing value is ``None``), and the manifest as written.

    Raises:
        FileNotFoundError: ``out_dir`` lacks ``results.csv`` or ``manifest.json``.
        ValueError: the files do not match each other or are not mlmdp-marl results.
    """
    out_dir = Path(out_dir)
    manifest_path = out_dir / MANIFEST_FILE
    results_path = out_dir / RESULTS_FILE
    for path in (manifest_path, results_path):
        if not path.is_file():
            raise FileNotFoundError(f"not a results directory: {out_dir} has no {path.name}")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as error:
        raise ValueError(f"{manifest_path} is not valid JSON: {error}") from None
    if not isinstance(manifest, dict) or manifest.get("schema") != SCHEMA:
        raise ValueError(
            f"{manifest_path} is not an mlmdp-marl manifest (expected schema {SCHEMA!r})"
        )
    types = {column["name"]: column["type"] for column in manifest.get("columns", [])}
    with results_path.open(newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = next(reader, [])
        if header != list(types):
            raise ValueError(
                f"{results_path} columns {header} do not match the manifest's {list(types)}"
            )
        rows = []
        for line_number, cells in enumerate(reader, start=2):
            if len(cells) != len(header):
                raise ValueError(
                    f"{results_path} line {line_number} has {len(cells)} fields; "
                    f"expected {len(header)}"
                )
            rows.append(
                {
                    name: _parse_cell(cell, types[name])
                    for name, cell in zip(header, cells, strict=True)
                }
            )
    if len(rows) != manifest.get("n_rows"):
        raise ValueError(
            f"{results_path} has {len(rows)} rows; the manifest says "
            f"{manifest.get('n_rows')} (truncated?)"
        )
    return rows, manifest


def make_manifest(
    experiment: str,
    config: Mapping[str, Any],
    *,
    started_at: float,
    finished_at: float | None = None,
    command: Sequence[str] | None = None,
) -> dict[str, Any]:
    """The manifest of one run of an experiment.

    Args:
        experiment: the registered experiment name (``mlmdp-marl plot`` uses it to find
            ``plot_results``).
        config: everything needed to rerun it (JSON values; paths, numpy scalars, dataclasses and
            ``FrozenParams`` are converted).
        started_at: ``time.time()`` when the run started.
        finished_at: ``time.time()`` when it finished; default now.
        command: the command line; default ``sys.argv``.
    """
    finished_at = time.time() if finished_at is None else finished_at
    manifest = {
        "schema": SCHEMA,
        "experiment": experiment,
        "config": to_json_value(config),
        "command": list(sys.argv if command is None else command),
        "started_at": _iso(started_at),
        "finished_at": _iso(finished_at),
        "wall_time_seconds": round(finished_at - started_at, 3),
    }
    manifest.update(environment_info())
    return manifest


def environment_info() -> dict[str, Any]:
    """Python, platform, package versions (None if absent) and where the code came from.

    ``git_revision`` is the commit the running code is, where that is known: the checkout
    holding it (an editable install or a source tree, ``git_dirty`` then says whether it has
    uncommitted changes), else the commit pip recorded for an install from a git URL, else
    the commit of the folder it was installed from (``pip install .``) if that folder is still
    a git checkout whose files at that commit are the installed ones. Otherwise it is None.
    ``source`` says which (:func:`source_info`).
    """
    packages = {name: _version(name, module) for name, module in _PACKAGES.items()}
    for name in _OPTIONAL_PACKAGES:
        packages[name] = _distribution_version(name)
    revision, dirty = _git_state()
    source = source_info(checkout=(revision, dirty))
    return {
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "packages": packages,
        "git_revision": source["revision"],
        "git_dirty": source["dirty"],
        "source": source,
    }


_OUR_PACKAGES = ("mlmdp_marl", "envs", "shared_library")
"""The top-level packages of the mlmdp-marl distribution."""


def source_info(*, checkout: tuple[str | None, bool | None] | None = None) -> dict[str, Any]:
    """Where the running mlmdp-marl comes from.

    Returns:
        dict with ``version`` (the installed distribution's, else ``mlmdp_marl.__version__``),
        ``install`` ("editable", "directory", "vcs" or "archive" from PEP 610's
        ``direct_url.json``; "unknown" without one, as after an install from an index; None:
        not installed), ``url`` (what it was installed from, if pip
        recorded it), ``files_sha256`` (a digest of the packages' ``.py`` files as imported:
        the code, whatever the install), ``revision`` and ``dirty`` (see
        :func:`environment_info`) and ``revision_from`` ("checkout", "vcs install", "install
        folder" or None).
    """
    import mlmdp_marl

    revision, dirty = _git_state() if checkout is None else checkout
    install, url, vcs_commit = _direct_url()
    files = _package_files()
    info: dict[str, Any] = {
        "version": _distribution_version("mlmdp-marl") or getattr(mlmdp_marl, "__version__", None),
        "install": install,
        "url": url,
        "files_sha256": _files_digest(files),
        "revision": revision,
        "dirty": dirty,
        "revision_from": "checkout" if revision else None,
    }
    if revision is None and vcs_commit:
        info.update(revision=vcs_commit, dirty=None, revision_from="vcs install")
    elif revision is None and install == "directory" and url and url.startswith("file://"):
        folder = _file_url_path(url)
        commit = _matching_commit(folder, files) if folder is not None else None
        if commit is not None:
            info.update(revision=commit, dirty=False, revision_from="install folder")
    return info


def _direct_url() -> tuple[str | None, str | None, str | None]:
    """(install kind, url, vcs commit) of mlmdp-marl from its ``direct_url.json`` (PEP 610)."""
    try:
        distribution = importlib.metadata.distribution("mlmdp-marl")
    except importlib.metadata.PackageNotFoundError:
        return None, None, None
    try:
        text = distribution.read_text("direct_url.json")
        record = json.loads(text) if text else None
    except (OSError, ValueError):
        record = None
    if not isinstance(record, dict):  # from an index, or by a tool that records nothing
        return "unknown", None, None
    url = record.get("url")
    if isinstance(record.get("vcs_info"), dict):
        return "vcs", url, record["vcs_info"].get("commit_id")
    if isinstance(record.get("dir_info"), dict):
        editable = bool(record["dir_info"].get("editable", False))
        return ("editable" if editable else "directory"), url, None
    return "archive", url, None


def _package_files() -> dict[str, Path]:
    """Relative path (``mlmdp_marl/lmdp.py``, ...) -> file, of our packages' ``.py`` files."""
    files = {}
    for name in _OUR_PACKAGES:
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        for folder in getattr(module, "__path__", []):
            root = Path(folder)
            for path in sorted(root.rglob("*.py")):
                files[f"{name}/{path.relative_to(root).as_posix()}"] = path
    return files


def _files_digest(files: Mapping[str, Path]) -> str | None:
    import hashlib

    if not files:
        return None
    digest = hashlib.sha256()
    for name in sorted(files):
        try:
            data = files[name].read_bytes()
        except OSError:
            return None
        digest.update(f"{name}\0{len(data)}\0".encode())
        digest.update(data)
    return digest.hexdigest()


def _file_url_path(url: str) -> Path | None:
    from urllib.parse import unquote, urlparse

    parsed = urlparse(url)
    if parsed.scheme != "file" or parsed.netloc not in ("", "localhost"):
        return None
    return Path(unquote(parsed.path))


def _matching_commit(folder: Path, files: Mapping[str, Path]) -> str | None:
    """The HEAD of the git checkout ``folder`` if its ``.py`` files of our packages at HEAD are
    exactly ``files`` (same paths, same contents), else None."""
    import hashlib

    if not files or not folder.is_dir():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", str(folder), "rev-parse", "HEAD"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
        listing = subprocess.run(
            ["git", "-C", str(folder), "ls-tree", "-r", head, "--", *_OUR_PACKAGES],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    committed = {}
    for line in listing.splitlines():
        meta, _, name = line.partition("\t")
        if name.endswith(".py"):
            committed[name] = meta.split()[2]
    if set(committed) != set(files):
        return None
    for name, path in files.items():
        try:
            data = path.read_bytes()
        except OSError:
            return None
        blob = hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()
        if blob != committed[name]:
            return None
    return head or None


def to_json_value(value: Any) -> Any:
    """``value`` as plain JSON types (dicts, lists, str, int, float, bool, None).

    Converts mappings (including ``FrozenParams`` and ``argparse.Namespace``), tuples and sets,
    ``pathlib`` paths, numpy scalars and arrays, and dataclass instances.

    Raises:
        TypeError: naming the type that has no JSON form.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (np.bool_, np.integer, np.floating)):
        return value.item()
    if isinstance(value, (int, float)):
        return value
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_json_value(dataclasses.asdict(value))
    if isinstance(value, argparse.Namespace):
        value = vars(value)
    if isinstance(value, Mapping):
        return {str(key): to_json_value(item) for key, item in value.items()}
    if isinstance(value, (set, frozenset)):
        return [to_json_value(item) for item in sorted(value)]
    if isinstance(value, (list, tuple)):
        return [to_json_value(item) for item in value]
    raise TypeError(f"cannot store a {type(value).__name__} in a manifest: {value!r}")


# --- CSV cells -----------------------------------------------------------------------------------


def _check_row(row: Any, index: int) -> Mapping[str, Any]:
    if not isinstance(row, Mapping):
        raise TypeError(f"rows[{index}] must be a dict; got {type(row).__name__}")
    checked = {}
    for key, value in row.items():
        if not isinstance(key, str):
            raise TypeError(f"rows[{index}] keys must be str; got {key!r}")
        if isinstance(value, (np.bool_, np.integer, np.floating)):
            value = value.item()
        if value is not None and not isinstance(value, (bool, numbers.Integral, float, str)):
            raise TypeError(
                f"rows[{index}][{key!r}] must be None, bool, int, float or str; "
                f"got {type(value).__name__}"
            )
        checked[key] = value
    return checked


def _columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    seen: dict[str, None] = {}
    for row in rows:
        for key in row:
            seen.setdefault(key, None)
    return list(seen)


def _column_type(rows: Sequence[Mapping[str, Any]], name: str) -> str:
    kinds = set()
    for row in rows:
        value = row.get(name)
        if value is None:
            continue
        if isinstance(value, bool):
            kinds.add("bool")
        elif isinstance(value, numbers.Integral):
            kinds.add("int")
        elif isinstance(value, float):
            kinds.add("float")
        else:
            kinds.add("str")
    if not kinds:
        return "str"
    if kinds == {"int", "float"}:
        return "float"
    if len(kinds) == 1:
        return kinds.pop()
    return "mixed"


def _format_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # shortest round-trip form; nan, inf, -inf included
    return str(value)


def _parse_cell(cell: str, kind: str) -> Any:
    if cell == "":
        return None
    if kind == "int":
        return int(cell)
    if kind == "float":
        return float(cell)
    if kind == "bool":
        return cell == "True"
    if kind == "str":
        return cell
    for parse in (int, float):  # "mixed": the most specific reading of each cell
        try:
            return parse(cell)
        except ValueError:
            pass
    return {"True": True, "False": False}.get(cell, cell)


# --- files ---------------------------------------------------------------------------------------


class _atomic_writer:
    """Context manager: a text handle on a temporary file renamed over ``path`` on success."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self):
        # open(..., "x") rather than mkstemp: the file gets the usual umask permissions
        suffix = f"{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp"
        self.temporary = self.path.with_name(f".{self.path.name}.{suffix}")
        self.handle = open(self.temporary, "x", encoding="utf-8", newline="")
        return self.handle

    def __exit__(self, kind, error, traceback):
        try:
            if kind is None:
                self.handle.flush()
                os.fsync(self.handle.fileno())
            self.handle.close()
            if kind is None:
                os.replace(self.temporary, self.path)
        finally:
            if self.temporary.exists():
                self.temporary.unlink()
        return False


def _dumps(manifest: Mapping) -> str:
    try:
        return json.dumps(to_json_value(manifest), indent=2) + "\n"
    except TypeError as error:
        raise TypeError(f"manifest: {error}") from None


def _iso(timestamp: float) -> str:
    moment = datetime.datetime.fromtimestamp(timestamp, tz=datetime.timezone.utc)
    return moment.isoformat(timespec="seconds")


def _version(distribution: str, module: str) -> str | None:
    version = _distribution_version(distribution)
    if version is not None:
        return version
    if module in sys.modules or distribution == "mlmdp-marl":
        try:
            return getattr(importlib.import_module(module), "__version__", None)
        except ImportError:
            return None
    return None


def _distribution_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def _git_state() -> tuple[str | None, bool | None]:
    """The revision and dirtiness of the git checkout holding mlmdp_marl, or (None, None)."""
    folder = Path(__file__).resolve().parent
    try:
        revision = subprocess.run(
            ["git", "-C", str(folder), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(folder), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None, None
    return (revision or None), bool(status.strip())
