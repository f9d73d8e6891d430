"""Power loss of real `ecu-runtime run` processes on vcan0, taking XCP writes: 20 SIGKILLs.

`python bench/power_loss.py --ecu-run` starts the service with a key file and a state directory,
a master on vcan0 connects, unlocks and writes `references.open_loop_lambda` and `regen_lambda`
as one DOWNLOAD block, a few times answered and once more killed at a random moment of it (the
service's process group: the whole ECU loses power); the next service on the same directory is
the restart. Its calibration, read back over XCP, must be the old or the new pair (never a mix,
never silently the shipped one: a refusal is a `calibration_refused` line); the audit log must
parse and have an accepted line for every write in force (a write the kill interrupted after its
pending line is resolved at start, and logged as `calibration_recovered`), none for one that
never took effect; a fifth of the kills also cut an audit line short or damage the working file
(a power cut's effects beyond a SIGKILL). The victims are forked from the command's process once it
has imported everything, so a restart costs about a second in the emulated guest instead of the
19 s of an interpreter start measured there.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
KILLS = 20


def test_killed_services_restart_with_the_old_or_the_new_calibration(tmp_path: Path, report_figure) -> None:
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "bench/power_loss.py", "--ecu-run", "--kills", str(KILLS), "--seed", "1",
         "--torn", "0.2", "--damage", "0.2", "--dir", str(tmp_path), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=900, check=False,
    )  # fmt: skip
    elapsed = time.monotonic() - started
    logs = "".join(
        f"\n--- {log.name}:\n" + "\n".join(log.read_text(errors="replace").splitlines()[-10:])
        for log in sorted(tmp_path.glob("ecu-*.log"))[-2:]
    )
    assert done.returncode == 0, f"{done.stderr[-3000:]}{done.stdout[-2000:]}{logs}"
    figures = json.loads(done.stdout)
    outcomes, writes = figures["outcomes"], figures["write_ms"]
    report_figure(
        f"power loss: {figures['kills']} SIGKILLs of `ecu-runtime run` during XCP writes in {elapsed:.0f} s "
        f"(the command's own start included); outcomes {outcomes}; kill points {figures['kill_points']}; "
        f"writes answered median {writes['median']} ms, max {writes['max']} ms (n={writes['n']}); "
        f"audit lines {figures['audit_lines_parsed']} parsed, {figures['audit_lines_skipped']} skipped "
        f"({figures['audit_lines_cut_by_kills']} cut short by a kill, the others injected), "
        f"outcomes {figures['audit_outcomes']}"
    )
    assert figures["violations"] == {}, figures["examples"]
    assert figures["kills"] == KILLS
    assert outcomes["corrupt"] == outcomes["default"] == 0
    assert sum(outcomes.values()) == KILLS
    if figures["injected"].get("damaged working.toml"):  # the service said it refused the file
        assert outcomes["refused-with-message"] > 0
