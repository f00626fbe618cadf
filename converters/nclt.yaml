# NCLT, as BEV-ODOM2 uses it: <date>/lb3_u_s_384/Cam5/<utime>.jpg (undistorted, scaled Ladybug3
# images) and <date>/ground_truth/groundtruth_<date>.csv; cam_params/ (K_cam5.csv, x_lb3_c5.csv)
# in the session folder or above it. Images are turned upright (90 degrees clockwise) and stored
# as JPEG at quality 95 (or --topic Cam5.codec=png). For the raw lb3/Cam5/*.tiff use nclt-lb3.
name: nclt
kind: nclt
cameras:
  Cam5: {image_dir: lb3_u_s_384/Cam5, codec: jpeg, quality: 95}
localisation:
  max_gap_s: 0.5
sync:
  stamp: header
  tolerance_ms: 1.0
