# Profile for raw ZJH-VO robot recordings (ROS1 .bag, ROS2 .db3 / .mcap folders, single .mcap).
name: zjhvo-robot
kind: bag
cameras:                       # order matters: the first camera is the reference for frame stamps
  cam_front_left:  {image_topic: /cam_front_left/image_raw/compressed,  info_topic: /cam_front_left/camera_info}
  cam_front_right: {image_topic: /cam_front_right/image_raw/compressed, info_topic: /cam_front_right/camera_info}
  cam_left:        {image_topic: /cam_left/image_raw/compressed,        info_topic: /cam_left/camera_info}
  cam_right:       {image_topic: /cam_right/image_raw/compressed,       info_topic: /cam_right/camera_info}
localisation:
  topic: /localization
  type: auto                   # auto | PoseStamped | PoseWithCovarianceStamped | Odometry | tf
  tf_parent: map               # used when type is tf
  tf_child: base_link
  stamp: header                # header | log
  max_gap_s: 0.5               # frames whose bracketing samples are further apart get no pose
calibration:
  source: camera_info          # camera_info (+ tf_static) | file
  tf_static_topic: /tf_static
  ego_frame: base_link
sync:
  stamp: header                # which stamp groups and timestamps frames: header | log
  tolerance_ms: 10.0           # camera stamps of one frame must agree within this
  reorder_window_s: 2.0        # how long a frame waits for late or out-of-order messages
