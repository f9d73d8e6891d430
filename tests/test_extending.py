"""A new CAN input the AFR step uses takes the four product files docs/extending.md names.

The test makes that change, from the DBC up, in a copy of the packages (a coolant temperature in
a new 100 ms message, sent by the virtual engine; the AFR step refuses a regeneration below
60 °C) and runs the copy in lockstep: the ECU receives the new message, its validity monitor
accepts it, and the mode follows its value. An edit that no longer applies means the steps have
changed: update docs/extending.md with them.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "tests" / "replay" / "scenarios" / "switch-and-regen-20s.toml"
REGEN = 2  # Mode.REGEN

EDITS: dict[str, list[tuple[str, str]]] = {
    "dbc/engine.dbc": [
        (
            "BO_ 272 CRANK_SYNC:",
            "BO_ 196 COOLANT: 8 ENGINE\n"
            ' SG_ Checksum : 0|8@1+ (1,0) [0|255] "" ECU\n'
            ' SG_ Counter : 8|4@1+ (1,0) [0|15] "" ECU\n'
            ' SG_ CoolantTemp : 16|8@1+ (1,-40) [-40|150] "degC" ECU\n\n'
            "BO_ 272 CRANK_SYNC:",
        ),
        (
            'BA_ "GenMsgCycleTime" BO_ 256 25;',
            'BA_ "GenMsgCycleTime" BO_ 196 100;\nBA_ "GenMsgCycleTime" BO_ 256 25;',
        ),
    ],
    "ecu_runtime/runtime/sensor_inputs.py": [
        (
            '    "target_lambda": InputSignal("LNT_REGEN_REQUEST", "TargetLambda"),\n',
            '    "target_lambda": InputSignal("LNT_REGEN_REQUEST", "TargetLambda"),\n'
            '    "coolant_temp_c": InputSignal("COOLANT", "CoolantTemp"),\n',
        ),
        (
            "    target_lambda: float | None\n\n",
            "    target_lambda: float | None\n    coolant_temp_c: float | None\n\n",
        ),
        (
            "        target_lambda: float | None,\n    ) -> None:\n",
            "        target_lambda: float | None,\n        coolant_temp_c: float | None,\n    ) -> None:\n",
        ),
        (
            "        self.target_lambda = target_lambda\n",
            "        self.target_lambda = target_lambda\n        self.coolant_temp_c = coolant_temp_c\n",
        ),
        (
            "None, False, self.target_lambda)",
            "None, False, self.target_lambda, self.coolant_temp_c)",
        ),
        (
            '            target_lambda=valid("target_lambda"),\n',
            '            target_lambda=valid("target_lambda"),\n'
            '            coolant_temp_c=valid("coolant_temp_c"),\n',
        ),
    ],
    "ecu_runtime/runtime/modes.py": [
        (
            "        elif inputs.regen_requested:\n",
            "        elif inputs.regen_requested and inputs.coolant_temp_c is not None"
            " and inputs.coolant_temp_c >= 60.0:\n",
        ),
    ],
    "hil_sim/signals.py": [
        ("MAX_LAMBDA_TRUTH = 6.0", "COOLANT_C = 90.0\nMAX_LAMBDA_TRUTH = 6.0"),
        (
            '        "HIL_TRUTH": {',
            '        "COOLANT": {"CoolantTemp": lambda tick: COOLANT_C},\n        "HIL_TRUTH": {',
        ),
    ],
}

RUN = """
import json, sys
import hil_sim.signals
from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import load_calibration
from ecu_runtime.simulation.lockstep import run_scenario
limit_blas_threads()
cal = load_calibration(sys.argv[1])
out = {}
for coolant_c in (20.0, 90.0):
    hil_sim.signals.COOLANT_C = coolant_c
    result = run_scenario(cal, sys.argv[2])
    out[str(coolant_c)] = {"modes": sorted({int(m) for m in result.trace.mode}),
                           "rx": result.rx_counters.get("COOLANT")}
print(json.dumps(out))
"""


def copy_with_the_new_input(into: Path) -> list[str]:
    """The packages and the contract, as source (a compiled build's extensions left out, so the
    edited modules are the ones imported), with `EDITS` applied; the files changed."""
    for name in ("ecu_runtime", "hil_sim", "dbc", "calibrations"):
        shutil.copytree(ROOT / name, into / name, ignore=shutil.ignore_patterns("*.so", "__pycache__"))
    for relative, edits in EDITS.items():
        path = into / relative
        text = path.read_text()
        for old, new in edits:
            assert text.count(old) == 1, f"{relative}: {old!r} no longer applies; update docs/extending.md"
            text = text.replace(old, new)
        path.write_text(text)
    return sorted(EDITS)


def test_a_new_can_input_used_by_the_afr_step_takes_four_product_files(tmp_path: Path) -> None:
    changed = copy_with_the_new_input(tmp_path)
    assert len(changed) <= 4
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    env.pop("ECU_RUNTIME_EXPECT_COMPILED", None)
    done = subprocess.run(
        [sys.executable, "-c", RUN, str(tmp_path / "calibrations" / "lean_burn_e85.toml"), str(SCENARIO)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    runs = json.loads(done.stdout)
    for run in runs.values():
        assert run["rx"] is not None and run["rx"]["accepted"] >= 190  # 10 frames/s for 20 s
    assert REGEN not in runs["20.0"]["modes"]
    assert REGEN in runs["90.0"]["modes"]
