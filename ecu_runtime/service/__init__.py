"""`ecu-runtime run` as a deployable service: real-time process set-up, signals, structured logs,
the systemd notification protocol, bus-health events and the safe last command.

Nothing here knows the control law: the service wraps the runtime that `runtime.app` builds.
"""
