"""XCP on CAN: calibration and measurement of the running runtime by an XCP master (docs/xcp.md).

The calibration schema defines the memory image (`layout`), writes are validated by the
calibration model and applied at a 25 ms boundary (`calibration_service`, `mailbox`), accepted
calibrations persist (`persistence`), access needs seed & key (`security`), and `a2l` describes it
all for the master. `runtime_hook.attach_xcp` wires it into a built runtime.
"""
