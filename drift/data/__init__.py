"""Registered real-car datasets: the registry (``data/registry.csv``) and verified fetching.

See :mod:`drift.data.registry`. Command line: ``python -m drift data list`` and
``python -m drift data fetch [--all | PATTERN...] [--mirror DIR]``.
"""

from drift.data.registry import (
    ChecksumError,
    FetchError,
    RegistryEntry,
    build_registry,
    fetch,
    find_by_sha256,
    load_registry,
    lookup,
    verify,
    write_registry,
)

__all__ = [
    "ChecksumError",
    "FetchError",
    "RegistryEntry",
    "build_registry",
    "fetch",
    "find_by_sha256",
    "load_registry",
    "lookup",
    "verify",
    "write_registry",
]
