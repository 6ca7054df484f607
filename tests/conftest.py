"""Shared test fixtures: MPI-safe temporary folders, serial-only marker, fast JIT options."""

import os
from pathlib import Path

# Fast, unoptimised form compilation for tests; DOLFINx reads this file on the first JIT.
os.environ["XDG_CONFIG_HOME"] = str(Path(__file__).parent / "jit-config")

from mpi4py import MPI

import pytest


def pytest_collection_modifyitems(config, items):
    if MPI.COMM_WORLD.size == 1:
        return
    skip = pytest.mark.skip(reason="serial-only test (runs when the suite runs on one rank)")
    for item in items:
        if "serial" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def mpi_tmp_path(tmp_path: Path) -> Path:
    """A temporary folder shared by all ranks (rank 0's)."""
    return Path(MPI.COMM_WORLD.bcast(str(tmp_path), root=0))
