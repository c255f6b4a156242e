"""The replay benchmark's log generator writes what ``sinsd sim --out`` writes (no timing
asserted: benchmarks are commands, not tests)."""

from __future__ import annotations

import subprocess
import sys

from tests.e2e.procs import ROOT, env


def test_make_can_log_equals_sinsd_sim_out(tmp_path):
    import can

    from sinsd.bench.daemon import make_can_log

    ours = make_can_log(tmp_path / "ours.log", duration_s=2.0, seed=4)
    ref = tmp_path / "ref.log"
    subprocess.run([sys.executable, "-m", "sinsd.cli.sim", "--scenario", "static", "--seed",
                    "4", "--duration", "2", "--out", str(ref)], cwd=ROOT, env=env(),
                   check=True, timeout=60)

    def frames(p):
        return [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(p))]

    a, b = frames(ours), frames(ref)
    assert len(a) > 3000 and a == b
