"""Frame fuzzing of the control loop: hostile CAN traffic mixed into the virtual engine's.

The runtime's real input stage and tasks run in lockstep with the virtual engine on the in-process
bus, a hostile node sends every kind of bad frame between the releases (`hostile`), and at every
release a checker (`checker`) holds the runtime to the contract's rules (`judge`), the mode
table, the injector limits and the adaptation's bounds, and compares it with a twin that got the
same traffic without the frames that fail E2E (`rig`). A violating input is shrunk (`shrink`) and
saved as a JSON case (`case`) that `tests/campaigns/regressions/` replays. `python
bench/fuzz_frames.py` runs the long campaign (`campaign`).
"""

from campaigns.frames.campaign import CampaignReport, run_campaign
from campaigns.frames.case import Case, load_case, replay, save_case
from campaigns.frames.checker import INVARIANTS, Violation
from campaigns.frames.rig import Rig, RigConfig, RunResult

__all__ = [
    "INVARIANTS",
    "CampaignReport",
    "Case",
    "Rig",
    "RigConfig",
    "RunResult",
    "Violation",
    "load_case",
    "replay",
    "run_campaign",
    "save_case",
]
