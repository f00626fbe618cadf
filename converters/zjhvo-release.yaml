# Profile for the published release tree ZJH-VO/Floor_XX/traj_N/<cam>/<sec>.<usec>.jpg,
# tum_gt.txt per trajectory and calibration.yaml at the root.
name: zjhvo-release
kind: release
cameras:
  cam_front_left:  {image_dir: cam_front_left}
  cam_front_right: {image_dir: cam_front_right}
  cam_left:        {image_dir: cam_left}
  cam_right:       {image_dir: cam_right}
localisation:
  file: tum_gt.txt             # also accepted: poses.txt
  max_gap_s: 0.5
calibration:
  source: file
  file: calibration.yaml       # searched in the trajectory folder, then upwards to the release root
sync:
  stamp: header                # file names carry the camera stamps
  tolerance_ms: 10.0
