# KITTI odometry: dataset/sequences/NN/image_2/NNNNNN.png, calib.txt (P0..P3, Tr), times.txt, and
# the ground truth dataset/poses/NN.txt (sequences 00-10; 11-21 convert with has_pose = false).
# Ego = the velodyne frame (REP-103) through Tr. The paper uses image_2 only; add image_0,
# image_1, image_3 for more cameras. PNGs are stored as published (codec png); for JPEG:
#   --topic image_2.codec=jpeg   (quality 95, or --topic image_2.quality=90)
name: kitti
kind: kitti
cameras:
  image_2: {image_dir: image_2, codec: png}
sync:
  stamp: header                # times.txt, shared by every camera of a frame
  tolerance_ms: 1.0
