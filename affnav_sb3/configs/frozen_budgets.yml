# Training budgets of the frozen networks that `--classifier/--encoder/--landscape auto` train
# once per dataset, and of the tool detector that `collect` trains as a dataset's last stage,
# keyed by the dataset's preset (its manifest's `preset`). Each entry is the
# trainer's command-line flags. A preset that is not listed gets each trainer's own defaults
# (`python -m affnav_sb3.perception.train_manipulation --help`, `train_encoder`,
# `train_landscape`), which made every network of `small`, `bench` and `full`, including the
# committed `results/bench/networks/`.
#
# tiny is the test preset (one floorplan per room type and split). Its networks exist to run
# the pipeline end to end, not to be good: the defaults (8 epochs of 12,000 frames for the
# classifier and the encoder) spend minutes per network there, these seconds. Its detector
# reads the frames directly (`--backbone none`: no encoder to train first).
tiny:
  classifier: [--epochs, 1, --train-frames, 960, --val-frames, 240]
  encoder: [--epochs, 1, --train-frames, 960, --val-frames, 240]
  landscape: [--epochs, 1, --frames, 480, --val-frames, 120]
  detector: [--backbone, none, --train-frames, 96, --val-frames, 48, --epochs, 1]
