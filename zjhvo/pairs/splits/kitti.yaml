# KITTI odometry as BEV-ODOM2 splits it: sequences 00-08 for training, 09 and 10 for testing
# (the sequences with published ground truth). Names as `zjhvo convert dataset/` writes them.
name: kitti-00-08-09-10
train: [kitti_00, kitti_01, kitti_02, kitti_03, kitti_04, kitti_05, kitti_06, kitti_07, kitti_08]
test: [kitti_09, kitti_10]
