# NCLT's published Ladybug3 images: <date>/lb3/Cam5/<utime>.tiff (distorted, sideways). They are
# undistorted with NCLT's own map (cam_params/U2D_Cam5_1616X1232.txt), turned upright and stored
# losslessly as PNG (or --topic Cam5.codec=jpeg). Ground truth and cam_params as for nclt.
name: nclt-lb3
kind: nclt
cameras:
  Cam5: {image_dir: lb3/Cam5, codec: png}
localisation:
  max_gap_s: 0.5
sync:
  stamp: header
  tolerance_ms: 1.0
