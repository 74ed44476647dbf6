"""The task library and hierarchy that many foragers share.

Modules: :mod:`~shared_library.library` (the library: members, records, the commit schedule,
views), :mod:`~shared_library.birth` (subtask-discovery rules), :mod:`~shared_library.provenance`
(creators and users of subtasks), :mod:`~shared_library.store` (checkpoints). The view record
foragers read is :class:`mlmdp_marl.view.LibraryView`, re-exported here.
"""

from importlib.metadata import PackageNotFoundError as _NoDistribution
from importlib.metadata import version as _distribution_version

from mlmdp_marl.view import LibraryView
from shared_library.library import SCHEMA_VERSION, Experience, SharedTaskLibrary

try:  # one source: the installed distribution's metadata (pyproject.toml)
    __version__ = _distribution_version("mlmdp-marl")
except _NoDistribution:  # a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["SCHEMA_VERSION", "Experience", "LibraryView", "SharedTaskLibrary"]
