"""Power loss during calibration writes: processes killed at random points of persisted writes
and each restart judged, writer processes on the host (`writes`) or real `ecu-runtime run`
processes taking XCP writes on SocketCAN (`ecu_processes`)."""
