"""Names every part of a run's recording agrees on: the application id, the file name and
the timelines (the recorders stamp rows on them, the blueprint lays plots out along them)."""

APP_ID = "sspql"
"""Application id of every recording of this project (the viewer groups recordings by it)."""

RECORDING_FILE = "recording.rrd"
"""File name of a run's recording inside its output directory."""

SIM_TIME, STEP, EPISODE = "sim_time", "step", "episode"
"""The timelines: simulated time (s, from the message stamps), learning step, task episode."""
