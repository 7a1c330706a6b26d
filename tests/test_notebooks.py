"""Every notebook in notebooks/ runs top to bottom (nbclient) and is committed without outputs."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
#: Per cell: the longest, notebook 07's robust solve, takes about 55 s (07 in all ~130 s, the
#: others under a minute each): the limit leaves twice that for a slower machine.
CELL_TIMEOUT_S = 120


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_is_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    dirty = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" and (c.outputs or c.execution_count)]
    assert not dirty, f"{path.name}: clear the outputs of cells {dirty} before committing"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path):
    from nbclient import NotebookClient
    from traitlets.config import Config

    nb = nbformat.read(path, as_version=4)
    config = Config()
    sockets = None
    if os.name != "nt":
        # Unix sockets in a folder of this test's own: over TCP a kernel's ports are picked free
        # and bound later by the kernel, and a kernel started at the same moment by the other
        # xdist worker (or a Dask test's worker) can take one in between ("Address already in
        # use", "Kernel died before replying to kernel_info": seen once in a full run). Under
        # /tmp, since a socket's path has at most ~100 characters (pytest's tmp_path on macOS
        # is longer).
        sockets = Path(tempfile.mkdtemp(prefix="fcopt-nb-", dir="/tmp" if Path("/tmp").is_dir() else None))
        config.KernelManager.transport = "ipc"
        config.KernelManager.ip = str(sockets / "kernel")
    client = NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3", config=config,
                            resources={"metadata": {"path": str(path.parent)}})
    try:
        client.execute()          # raises CellExecutionError naming the cell on any error
    finally:
        if sockets is not None:
            shutil.rmtree(sockets, ignore_errors=True)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
