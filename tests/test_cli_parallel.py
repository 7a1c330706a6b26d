"""Runs started together never collide: each claims its own folder before it works."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
P116 = str(ROOT / "problems" / "prototype-116.toml")
SMALL = ["--set", "grid.cells_per_volume=2", "--set", "grid.cells_pipe=2", "--set", "simulation.duration_s=1"]


def test_parallel_runs_each_get_a_complete_folder(tmp_path):
    """The issue's loop ``for q in 80 90 100; do fcopt simulate ... & done; wait``, plus a twin.

    Started together, the runs usually share the second of their folder names; two of them
    are identical, so they also share the hash and one takes the suffix.
    """
    flows = [80, 90, 100, 90]
    procs = [subprocess.Popen([sys.executable, "-m", "fcopt", "simulate", P116, *SMALL,
                               "--set", f"flow.flow_m3_per_h={q}", "-q"], cwd=tmp_path, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=os.environ.copy()) for q in flows]
    outputs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err
    folders = [Path(tmp_path / out.split("results=")[1].strip()) for out, _ in outputs]
    assert len(set(folders)) == len(flows)
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == sorted(f.name for f in folders)
    for q, folder in zip(flows, folders, strict=True):
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["provenance"]["override_changes"][-1] == {"key": "flow.flow_m3_per_h", "old": 116.0,
                                                                  "new": q}
        assert (folder / "simulation.csv").read_text().splitlines()[2].startswith(f"# flow: {q} m3/h")
        assert not (folder / ".fcopt-claim").exists()
    # identical inputs: the same hash in the name; different flows: different hashes
    digests = [f.name.split("-")[-1] if not f.name.endswith("-2") else f.name.split("-")[-2] for f in folders]
    assert digests[1] == digests[3] and len({digests[0], digests[1], digests[2]}) == 3
