# Parameters of insmapper_node (docs/spec/ros.md section 2); defaults for the nuScenes rig.
/**:
  ros__parameters:
    # Model order; the first camera is the reference whose stamp every output carries.
    cameras: [cam_front, cam_front_right, cam_front_left, cam_back, cam_back_left, cam_back_right]
    image_transport: compressed            # compressed | raw
    image_topic_format: /cameras/{camera}/image_rect   # '/compressed' appended when compressed
    camera_info_topic_format: /cameras/{camera}/camera_info
    input:
      qos: sensor_data                     # sensor_data (best effort) | reliable (docs/node.md)
      max_image_pixels: 16777216           # largest CameraInfo width x height (4096 x 4096)
      reduced_decode: true                 # JPEGs at 1/2-1/8 when that covers 2x the model input
    frame_id: base_link
    calibration:
      source: tf                           # tf (/tf_static) | file
      file: ''                             # rig calibration YAML for source: file
    model:
      checkpoint: ''                       # '' = bundled checkpoint, else fresh weights
      preset: small_lite                   # preset name or model config YAML (fresh weights)
      device: auto                         # auto | cpu | cuda
      precision: auto                      # auto | fp32 | fp16 | bf16
      threads: 0                           # CPU threads; 0 = torch default (1 is best on a small shared CPU)
      bev_frame: ''                        # MapTR models: '' = nuScenes lidar pose | TF frame | 'x y z yaw_deg [pitch roll]'
    can_bus:                               # MapTR models only (docs/node.md, MapTR models)
      odometry_topic: ''                   # nav_msgs/Odometry; '' = not subscribed
      imu_topic: ''                        # sensor_msgs/Imu; '' = not subscribed
      max_age_s: 0.5                       # older (by stamp) than this from the set: zeros
    sync:
      slop_s: 0.06
      max_lead_s: 2.0                      # drop images stamped this far ahead of the others
    output:
      score_threshold: 0.3
      max_elements: 50
      markers: true
    diagnostics:
      period_s: 1.0
