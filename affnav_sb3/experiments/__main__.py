"""``python -m affnav_sb3.experiments``."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "2")  # before torch loads: the runs' evaluations too

from affnav_sb3.experiments.cli import main  # noqa: E402

main()
