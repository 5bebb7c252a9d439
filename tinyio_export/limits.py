"""Bounds shared by the configs and the command line (importing this loads nothing heavy).

The runtime keeps the same window bound (`tinyio_runtime.model.MAX_WINDOW`): the runtime never imports us.
"""

MAX_WINDOW = 65536  # samples: 5.5 minutes at 200 Hz; inertial-odometry windows are 1-4 s
