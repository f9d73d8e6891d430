"""CAN layer: the DBC contract, E2E protection, TX encoding, debounced RX validity and the bus.

It knows nothing of control: the executive wires it to the tasks (see `ecu_runtime.runtime.app`).
"""
