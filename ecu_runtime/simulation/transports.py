"""The in-process buses a simulation runs on: `lockstep` (`lockstep_bus`, single-threaded) or
python-can's thread-safe `virtual`. Named apart from both so that `ecu-runtime sim --help` lists
them without importing python-can."""

TRANSPORTS = ("lockstep", "virtual")
