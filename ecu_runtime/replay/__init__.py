"""Rig-log replay and recording: python-can logs in, the same runtime in simulated time, logs out.

`log_reader` reads any python-can log format and survives malformed records, `log_writer` writes
one; `frames` sorts a log into what the runtime receives, the virtual engine's ground truth and
the live ECU's own frames, and decodes columns of them; `frame_feed` hands the sensor frames to
the runtime as simulated time passes and `sent_frames` keeps what it sends; `offline` runs the
replay and its metrics; `comparison` checks a
replay against the live ECU it was recorded from; `playback` puts a log's frames on a real bus in
real time; `recording` writes a bus to a log; `progress` is the terminal progress bar. The in-process
closed loop whose log a replay is tested against is `simulation.capture`'s.
"""
