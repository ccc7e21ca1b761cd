"""``python -m affnav_sb3.experiments``."""

from affnav_sb3.experiments.cli import main

main()
