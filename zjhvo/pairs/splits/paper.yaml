# The default ZJH-VO split, after BEV-ODOM2: 8 trajectories for training, 4 for testing,
# one test trajectory per floor (09, 04, 01, 00).
#
# ASSUMPTION: the paper does not say WHICH trajectory of each floor is the test one. This file
# assumes traj_3 of every floor. Edit it (or pass your own file with --split FILE) if you know
# better; names are sequence names as `zjhvo convert ZJH-VO/` writes them, and may be globs.
name: paper-8-4
assumption: "assumed, not stated in the paper: the test trajectory of each floor is traj_3"
train:
  - Floor_00_traj_1
  - Floor_00_traj_2
  - Floor_01_traj_1
  - Floor_01_traj_2
  - Floor_04_traj_1
  - Floor_04_traj_2
  - Floor_09_traj_1
  - Floor_09_traj_2
test:
  - Floor_09_traj_3
  - Floor_04_traj_3
  - Floor_01_traj_3
  - Floor_00_traj_3
