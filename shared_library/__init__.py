"""The task library and hierarchy that many foragers share (ARCHITECTURE sections 2 and 4).

Modules: :mod:`~shared_library.library` (the library: members, records, the commit schedule,
views), :mod:`~shared_library.birth` (subtask-discovery rules), :mod:`~shared_library.provenance`
(creators and users of subtasks), :mod:`~shared_library.store` (checkpoints). The view record
foragers read is :class:`mlmdp_marl.view.LibraryView`, re-exported here.
"""

from mlmdp_marl.view import LibraryView
from shared_library.library import SCHEMA_VERSION, Experience, SharedTaskLibrary

__all__ = ["SCHEMA_VERSION", "Experience", "LibraryView", "SharedTaskLibrary"]
