# weedseg_ros parameters a user may need to set; generated from the nodes' declarations (descriptions as
# comments), read at start-up.  '/**/<node>' is that node in any namespace (__ns:=/robot1); '/**' (last) is
# the robot's frames and calibration, QoS and diagnostics, each node reading the ones it uses.  It comes last
# because rcl files '-p name:=value' under '/**' and applies sections in the order they first appear: so a -p
# on the command line wins over every section here.  Expert settings keep their defaults in code and are
# listed in config/advanced.yaml (give it after this file to change one).  Doubles are written with a decimal
# point (rcl refuses a list that mixes 0 and 0.3).

/**/pose_corrector:
  ros__parameters:
    sensor: "cloud3d"  # lidar type: 'cloud3d' (plane fit) or 'linescan' (line in the scan plane) (one of: cloud3d, linescan)
    nominal_height: 0.0  # nominal height of base_link over the ground when level (m) (in [-10.0, 10.0])
    range_smoothing_window: 0  # edge-preserving range smoothing along each scan line before the fit and the levelling: neighbours averaged on each side (0 = off; 4 for a VLP-16); see core.range_filter (in [0, 64])
    max_roll: 0.2  # largest plausible |roll| of base_link w.r.t. the ground (rad) (in [0.0, 1.5])
    max_pitch: 0.2  # largest plausible |pitch| of base_link w.r.t. the ground (rad) (in [0.0, 1.5])
    height_band: 0.15  # plausible |z - nominal_height| (m) (in [0.0, 10.0])
    min_range: 0.5  # points closer to the lidar are not used for the fit (m) (in [0.0, 1000.0])
    max_range: 10.0  # points farther from the lidar are not used for the fit (m) (in [0.01, 1000.0])
    smoothing: 0.0  # exponential smoothing of roll/pitch/z: new = s*old + (1-s)*measured (0 = none) (in [0.0, 0.999])
    imu_mode: "none"  # IMU roll/pitch: 'none', 'replace' the lidar's, or 'fuse' (weighted mean) (one of: none, replace, fuse)
    imu_weight: 0.5  # weight of the IMU in 'fuse' mode (in [0.0, 1.0])
    coordinate_scale: 1.0  # the lidar's x, y, z are multiplied by this into metres (0.001 for a cloud in millimetres); integer coordinates (INT16 / INT32 fields) become float32 first, so levelled ones are never truncated (in [1e-09, 1000000.0])

/**/scan_integrator:
  ros__parameters:
    point_time_field: "auto"  # per-point time field for motion compensation during the sweep: 'auto' recognises the supported drivers' fields (velodyne and the line-scan conversion 'time', ouster 't', nebula 'time_stamp', livox and hesai 'timestamp'), their units and whether they count from the scan stamp, and places a scan with none of them at its stamp (said once); a field name is read with point_time_unit / point_time_relative and a scan without it is refused; '' = off
    point_time_unit: "s"  # unit of a named point_time_field (not used by 'auto') (one of: s, ns)
    point_time_relative: true  # a named point_time_field counts from the scan stamp, else it is absolute (not used by 'auto')
    max_scans: 10  # scans kept in the ring buffer (oldest evicted first) (in [1, 100000])
    decay_time: 0.0  # scans older than this w.r.t. the newest stamp are evicted (s, 0 = off) (in [0.0, 1000000.0])
    voxel_size: 0.0  # edge of the downsampling voxel (m, 0 = off); newest point per voxel is kept (in [0.0, 100.0])
    min_move_distance: 0.0  # add a scan only if moved this far since the last added one (m, 0 = off) (in [0.0, 1000.0])
    min_move_angle: 0.0  # or turned this much since the last added one (rad, 0 = off) (in [0.0, 3.141592653589793])
    x_min: -2.0  # crop window, base_footprint x minimum (m) (in [-10000.0, 10000.0])
    x_max: 6.0  # crop window, base_footprint x maximum (m) (in [-10000.0, 10000.0])
    y_min: -3.0  # crop window, base_footprint y minimum (m) (in [-10000.0, 10000.0])
    y_max: 3.0  # crop window, base_footprint y maximum (m) (in [-10000.0, 10000.0])
    crop_z: false  # also crop by base_footprint z in [z_min, z_max]
    z_min: -1.0  # crop window, base_footprint z minimum (m), used if crop_z (in [-10000.0, 10000.0])
    z_max: 3.0  # crop window, base_footprint z maximum (m), used if crop_z (in [-10000.0, 10000.0])

/**/colouriser:
  ros__parameters:
    ground_time_offset: 0.05  # a scan's ground correction is taken to hold this long after the scan stamp [s]: a plane fit over a whole 3-D lidar sweep describes the middle of the sweep (half the sweep period, 0.05 for a 10 Hz VLP-16; about 0 for a line scan); the camera's correction is interpolated between the two nearest ones (in [0.0, 1.0])
    camera_time_offset: 0.0  # a camera image was exposed at its stamp plus this [s]: a driver that stamps a frame when it arrives is late by the camera's latency (e.g. -0.04 for a USB camera 40 ms late); the camera pose is taken at the exposure (weedseg_ros camera-offset estimates it from a recording) (in [-0.5, 0.5])
    rectified: false  # project onto the rectified image (R, P) instead of the raw distorted image (K, D)
    occlusion_test: true  # z-buffer test: points hidden behind nearer points get no colour
    drop_invalid: true  # drop points outside the image or occluded (else keep them, flagged by a UINT8 'visible' field): a point without a colour cannot be classified by colour and texture
    sync.max_interval: 0.2  # largest stamp spread of a matched set [s] (0: no limit) (in [0.0, 60.0])
    image_transport: "raw"  # camera images as raw Image on the image topic, or 'compressed' (CompressedImage, JPEG or PNG) on <image topic>/compressed, as image_transport publishes and many bags record them (one of: raw, compressed)

/**/feature_extractor:
  ros__parameters:
    model_path: ""  # model file (.npz) written by the training tool: its feature settings and colour reference are used (required; give the classifier's)

/**/classifier:
  ros__parameters:
    model_path: ""  # model file written by the training tool (.npz, required)
    publish_overlay: true  # publish /weedseg/overlay (needs /weedseg/coloured/image)
    colour_mode: "class"  # rgb of the classified cloud: 'class' colours or the 'original' colour (one of: class, original)
    unknown_below: 0.0  # predictions less confident than this become UNKNOWN (in [0.0, 1.0])
    keep_features: false  # keep the feature fields in /weedseg/classified

/**/plant_mapper:
  ros__parameters:
    map_period: 1.0  # period of /weedseg/map [s] (in [0.05, 3600.0])
    publish_markers: true  # publish /weedseg/plants/markers for RViz
    voxel_size: 0.015  # edge of the map's voxels [m] (in [0.005, 0.1])
    window_radius: 4.0  # voxels farther than this from the newest cloud's centre (ground plane) are forgotten [m] (in [0.2, 1000.0])
    forget_after: 60.0  # voxels without new evidence for this long are forgotten [s] (in [0.1, 86400.0])
    crop_protection_radius: 0.05  # a weed is treatable only if its centre is this far plus its own radius from every crop plant's extent [m] (in [0.0, 2.0])
    min_target_confidence: 0.6  # weed plants less confident than this are never treatable (in [0.0, 1.0])
    row_prior: "off"  # crop-row prior: 'auto' estimates the crop rows from the map's crop plants and makes a crop plant off every row a weed; 'off' keeps the classes as voted (one of: auto, off)

/**:
  ros__parameters:
    odom_frame: "odom"  # odometry (world) frame
    base_frame: "base_link"  # robot body frame
    footprint_frame: "base_footprint"  # base_link projected onto the levelled ground
    lidar_to_base: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # lidar pose in base_link: x, y, z [m], roll, pitch, yaw [rad] (the calibration) (each value in [-100.0, 100.0])
    imu_frame: "base_link"  # frame_id the IMU messages carry (others are dropped as wrong_frame)
    imu_to_base: [0.0, 0.0, 0.0]  # IMU orientation in base_link: roll, pitch, yaw (rad); the IMU's attitude is turned into base_link's with it (each value in [-3.141592653589793, 3.141592653589793])
    camera_to_base: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # camera optical frame pose in base_link: x, y, z [m], roll, pitch, yaw [rad] (the calibration)
    qos.input_reliability: "best_effort"  # reliability of sensor inputs (sensor-data profile by default) (one of: best_effort, reliable)
    qos.output_reliability: "reliable"  # reliability of outputs and of inputs from other weedseg nodes (one of: best_effort, reliable)
    diagnostics.period: 1.0  # period of the /diagnostics status [s] (in [0.05, 60.0])
