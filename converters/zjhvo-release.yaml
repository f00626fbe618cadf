# Profile for the published release tree ZJH-VO/Floor_XX/traj_N/<cam>/<sec>.<usec>.jpg,
# tum_gt.txt per trajectory and calibration.yaml at the root. For renamed folders or files,
# copy it and change image_dir, localisation.file or calibration.file (zjhvo inspect proposes them).
name: zjhvo-release
kind: release
cameras:
  cam_front_left:  {image_dir: cam_front_left}
  cam_front_right: {image_dir: cam_front_right}
  cam_left:        {image_dir: cam_left}
  cam_right:       {image_dir: cam_right}
localisation:
  file: tum_gt.txt             # then poses.txt (the release README's name)
  max_gap_s: 0.5
calibration:
  source: file
  file: calibration.yaml       # then calibration.txt; searched from the trajectory folder up to the root
sync:
  stamp: header                # file names carry the camera stamps
  tolerance_ms: 10.0
