"""Playback in rerun: a run, a run laid over its twin, or a whole campaign, as ``.rrd`` recordings.

``data`` asks the analysis stage for everything it shows (frames, attitude, derivatives, DSE,
the comparison); ``recording`` turns that into rerun columns (``send_columns`` only, never one
``log`` call per sample) under a stored default blueprint.
"""
