# Oxford Radar RobotCar: <run>/mono_rear/<us>.png (Bayer, demosaiced and undistorted with the
# SDK's models/mono_rear_distortion_lut.bin), mono_rear.timestamps, gps/ins.csv; the SDK's models/
# and extrinsics/ folders in the run folder or above it. Stored losslessly as PNG (or
# --topic mono_rear.codec=jpeg). Already rectified colour folders: image_dir: mono_rear_rect.
name: oxford
kind: oxford
cameras:
  mono_rear: {image_dir: mono_rear, codec: png}
localisation:
  max_gap_s: 0.1               # the INS runs at 50 Hz
sync:
  stamp: header
  tolerance_ms: 1.0
