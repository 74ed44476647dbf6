"""The task library and hierarchy that many foragers share (ARCHITECTURE sections 2 and 4)."""

from shared_library.library import SCHEMA_VERSION, Experience, LibraryView, SharedTaskLibrary

__all__ = ["SCHEMA_VERSION", "Experience", "LibraryView", "SharedTaskLibrary"]
