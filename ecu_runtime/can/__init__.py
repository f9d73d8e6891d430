"""CAN layer: the DBC contract and one layout per message (`layout`: how each signal is decoded and
a frame judged, also over whole logs: `columns`), E2E protection, TX encoding, debounced RX
validity and the bus.

It knows nothing of control: the executive wires it to the tasks (see `ecu_runtime.runtime.app`).
"""
