# weedseg_ros expert settings: algorithm internals, queue sizes, sync and odometry-history internals.  Their
# defaults (written here, generated from the nodes' declarations) suit every robot we know; change one by giving
# this file, or a file of your own with just that entry, after config/weedseg.yaml:
#   --ros-args --params-file config/weedseg.yaml --params-file config/advanced.yaml
# The feature settings at the end are for the training tools only: the nodes take them from the model file.

/**/pose_corrector:
  ros__parameters:
    method: "mlesac"  # robust estimator: 'ransac' (inlier count) or 'mlesac' (mixture likelihood) (one of: ransac, mlesac)
    range_smoothing_tolerance: 0.04  # neighbours further than this (m) in range from the local surface are not averaged (keeps plant edges); about 1.5x the lidar's range noise (larger ones smooth the relief that tells small weeds) (in [0.0, 10.0])
    iterations: 256  # hypotheses sampled per scan (scored together, vectorised) (in [1, 100000])
    max_iterations: 2048  # when the best hypothesis so far leaves an all-ground sample less than 99 % likely (a low ground fraction), more hypotheses are drawn, 'iterations' at a time, up to this many (in [1, 1000000])
    score_points: 1024  # random subsample of prefiltered points used to score hypotheses (in [16, 1000000])
    inlier_threshold: 0.05  # point-to-plane/line distance of an inlier (m); MLESAC sigma = half (in [0.0001, 1.0])
    min_inliers: 50  # minimum inlier count for an estimate to be accepted (in [3, 10000000])
    min_inlier_fraction: 0.15  # minimum inliers / prefiltered points for acceptance (in [0.0, 1.0])
    ground_window: 0.3  # prefilter: |height above the expected ground| allowed at the robot (m) (in [0.01, 10.0])
    tracking_slope: 0.05  # prefilter widening per metre of horizontal distance while tracking the last good estimate (tan of an angle); the nominal prefilter uses max_roll/max_pitch instead (in [0.0, 2.0])
    below_margin: 0.1  # a point this far below the fitted ground counts as 'below ground' (m) (in [0.0, 10.0])
    max_below_fraction: 0.05  # reject a fit with more in-range points below the ground than this (a plane cutting through the true ground has many) (in [0.0, 1.0])
    min_inlier_spread: 0.5  # 3-D: minimum std of the inliers along their second principal axis (m); a plane cutting the true ground in a strip has little (in [0.0, 100.0])
    refine: true  # refine the best hypothesis by least squares (eigen-decomposition) on its inliers
    height_average_scans: 200  # line scan: scans in the long-run average of the implied height (in [1, 10000000])
    height_prior_scans: 10  # line scan: weight of the nominal height in that average, in scans (steadies the first scans; forgotten like any scan) (in [0, 10000000])
    imu_max_age: 0.1  # IMU sample used only if within this time of the scan stamp (s) (in [0.0, 10.0])
    random_state: 0  # seed of the hypothesis sampler (in [0, inf])

/**/scan_integrator:
  ros__parameters:
    wait_queue_size: 10  # scans newer than the odometry that may wait for it (in [0, 1000])
    max_wait: 1.0  # a waiting scan is dropped once a scan this much newer arrived [s] (in [0.0, 60.0])
    point_time_span: 1.0  # per-point times further than this from the scan stamp are impossible (a wrong unit): the scan is dropped as point_time_units [s]; above the sweep period of the lidar (in [0.001, 60.0])
    odometry.max_age: 10.0  # how long odometry poses are kept [s] (in [0.1, 3600.0])
    odometry.max_gap: 0.5  # never interpolate between poses further apart than this [s] (0: no limit) (in [0.0, 3600.0])
    odometry.max_extrapolation: 0.0  # extrapolate this far beyond the newest/oldest pose [s] (in [0.0, 1.0])
    odometry.jump_translation: 0.5  # a step between two poses larger than this is reported as a jump [m] (0: off) (in [0.0, 1000.0])
    odometry.jump_rotation: 0.5  # a rotation step larger than this is reported as a jump [rad] (0: off) (in [0.0, 7.0])

/**/colouriser:
  ros__parameters:
    wait_queue_size: 5  # matched sets whose image is newer than the odometry that may wait (in [0, 100])
    ground_history_size: 20  # ground corrections kept to interpolate the one at an image stamp (the set waits for its next cloud, so the newest correction is usually of a scan after the image) (in [1, 1000])
    zbuffer_cell_px: 2  # z-buffer cell size in pixels (coarser is faster) (in [1, 64])
    splat_radius_m: 0.012  # radius (m) each point covers when it occludes; about half the largest point gap on a surface (in [0.0, 1.0])
    min_splat_px: 2  # smallest occluding half-width in pixels (far points) (in [0, 256])
    max_splat_px: 24  # largest occluding half-width in pixels (near points) (in [0, 256])
    depth_tolerance_rel: 0.03  # visible if depth <= local min depth * (1 + rel) + abs: the relative part (in [0.0, 10.0])
    depth_tolerance_abs: 0.03  # the absolute part (m) of the depth tolerance (in [0.0, 100.0])
    min_depth: 0.05  # points nearer than this (m, along the optical axis) are ignored (in [0.0, inf])
    sampling: "nearest"  # image sampling at the projected point (one of: nearest, bilinear)
    sync.queue_size: 10  # messages kept per input while looking for the best set (in [1, 1000])
    sync.age_penalty: 0.1  # penalty per second of lateness of a later candidate set (in [0.0, 100.0])
    sync.lower_bounds: [0.04, 0.01, 0.01]  # least time between two messages of the cloud, image, camera info inputs [s] (1 / the highest rate each can have: the defaults hold for lidars up to 25 Hz and cameras up to 100 Hz); with them a set is sent as soon as no later message can beat it, with 0 it waits for the next message of every input (one sensor period of latency) (each value in [0.0, 60.0])
    odometry.max_age: 10.0  # how long odometry poses are kept [s] (in [0.1, 3600.0])
    odometry.max_gap: 0.5  # never interpolate between poses further apart than this [s] (0: no limit) (in [0.0, 3600.0])
    odometry.max_extrapolation: 0.0  # extrapolate this far beyond the newest/oldest pose [s] (in [0.0, 1.0])
    odometry.jump_translation: 0.5  # a step between two poses larger than this is reported as a jump [m] (0: off) (in [0.0, 1000.0])
    odometry.jump_rotation: 0.5  # a rotation step larger than this is reported as a jump [rad] (0: off) (in [0.0, 7.0])

/**/feature_extractor:
  ros__parameters:
    pairing_capacity: 5  # clouds/images kept per stream while waiting for the same-stamp partner (in [1, 100])
    observation.min_margin: 0.0  # a visible point is observed once its pixel lies this far inside the image [px] (0: at first sight; a point never seen so far inside stays unclassified) (in [0.0, 10000.0])
    observation.better_margin: 0.0  # observed once more when a later image has it this far inside [px] (e.g. 16: a view with whole texture windows; costs about a fifth more work per frame); 0 = the first view only (in [0.0, 10000.0])
    # training only (weedseg_ros train / demo): the feature settings a model is trained with
    groups: ["range", "canopy", "colour", "gray", "laws", "lbp", "blob"]  # feature groups: range, canopy, colour, texture (= gray, hog, fourier, laws, lbp) or single texture groups, blob
    k_neighbours: 16  # k of the k-NN neighbourhood for z std, normal and curvature (in [3, 512])
    radius: 0.0  # neighbours farther than this are ignored [m]; 0 = no limit (in [0.0, 10.0])
    canopy_cell: 0.01  # cell of the canopy group's top-view grid [m] (in [0.002, 0.2])
    canopy_radius: 0.08  # canopy mean, spread and cover are taken within this distance in the ground plane [m] (in [0.0, 1.0])
    canopy_ground_radius: 0.25  # canopy relief and cover compare with the mean height within this distance in the ground plane [m] (in [0.0, 2.0])
    canopy_min_height: 0.03  # a point counts as raised (canopy cover) this far above the mean height around it [m] (in [0.0, 1.0])
    gray_window: 15  # window of gray mean/variance [px, odd] (in [3, 127])
    hog_window: 15  # window of the orientation histogram [px, odd] (in [3, 127])
    hog_bins: 8  # orientation bins over [0, pi) (in [2, 36])
    fourier_window: 16  # patch size of the Fourier histogram [px] (in [4, 256])
    fourier_bins: 6  # radial frequency rings of the Fourier histogram (in [1, 32])
    laws_window: 15  # window of Laws' texture energy (and of its mean removal) [px, odd] (in [5, 127])
    laws_masks: ["L5E5", "E5S5", "E5E5", "S5S5", "R5R5", "L5S5", "L5R5", "E5R5", "S5R5"]  # Laws masks as pairs of L5/E5/S5/R5/W5; XY and YX energies are averaged
    blob_window: 41  # window of the blob group's vegetation cover and colour [px, odd] (in [3, 255])
    lbp_window: 15  # window of the LBP histogram [px, odd] (in [3, 127])
    lbp_radius: 1.0  # LBP circle radius [px] (in [1.0, 8.0])
    lbp_points: 8  # LBP sampling points on the circle (P+2 uniform codes) (in [4, 24])
    normalisation: "soil_balance"  # colour normalisation against the model's colour reference: soil_balance (white balance on the soil pixels), soil_histogram (the soil pixels' histogram matched to the reference soil's), histogram (the whole image's histogram matched: shifts the plants' colours with their cover) or none (images as they are) (one of: none, soil_balance, soil_histogram, histogram)
    vari_min_denominator: 0.02  # VARI is 0 where |G + R - B| (channels in [0, 1]) is below this (in [1e-06, 1.0])
    vari_limit: 5.0  # VARI is clipped to +-this (in [0.1, 1000.0])

/**/classifier:
  ros__parameters:
    pairing_capacity: 30  # classified clouds/images kept while waiting for the same-stamp partner (the images wait out the feature extractor: 3 s at 10 Hz) (in [1, 100])
    overlay_radius: 1  # half-width of the square drawn per point in the overlay [px] (in [0, 20])
    smoothing.knn_neighbours: 0  # k of the confidence-weighted k-NN majority vote (the point itself included); 0 = off (in [0, 256])
    smoothing.knn_radius: 0.05  # neighbours farther than this do not vote in the k-NN step [m]; 0 = no limit (in [0.0, 5.0])
    smoothing.component_radius: 0.03  # CROP/WEED points closer than this belong to one plant object [m]; 0 = no component vote (in [0.0, 1.0])
    smoothing.weed_share: 0.5  # a plant object is WEED only if WEED holds at least this share of its confidence-weighted votes (in [0.0, 1.0])

/**/plant_mapper:
  ros__parameters:
    update_period: 0.2  # a classified cloud stamped less than this after the last one used is passed over: its points come again in the next clouds with their newest labels (a point stays in the buffer ~1 s) [s]; 0 = every cloud (in [0.0, 10.0])
    position_half_life: 0.5  # a return's position counts half as much in its plant's centre and extent after this long [s] (the newest views of a plant are the nearest and steepest; odometry drifts); 0 = all returns alike (in [0.0, 3600.0])
    max_voxels: 400000  # at most this many voxels are kept (the most recently updated) (in [100, 50000000])
    link_distance: 0.03  # plant columns whose centres are at most this far apart belong to one plant [m] (in [0.005, 0.5])
    min_plant_voxels: 3  # fewer crop/weed voxels than this are not a plant (in [1, 100000])
    association_distance: 0.05  # a plant keeps the id of the previous update's plant whose centre is at most this far [m] (in [0.001, 1.0])
    track_timeout: 2.0  # an id not matched for this long is closed [s] (in [0.0, 3600.0])
    confirm_updates: 4  # a plant is reported once it was found in this many updates (one plant per update; its id from the first); fragments seen once never are; 1 = at once (in [1, 1000])
    stem_height_fraction: 0.5  # a weed's centre (its stem) is the mean of its returns in its voxels at most this fraction of its height above its lowest one (a plant meets the ground at its stem; 1 = all its returns) (in [0.0, 1.0])
    row_tolerance: 0.08  # with the row prior, a crop plant whose disc is farther than this from every crop row is a weed [m] (in [0.005, 2.0])
    row_min_voxels: 20  # the rows are estimated once this many crop voxels are within row_radius (in [1, 10000000])
    row_min_share: 0.05  # a crop row needs this share of the strongest row's crop returns (a few weeds called crop make no row) (in [0.0, 1.0])
    row_outside: 0.3  # beyond the outermost rows a crop plant is judged only up to this far from them (farther, a row not seen yet may be there) [m] (in [0.0, 100.0])
    row_min_length: 0.4  # a crop row's plants span at least this along the rows (a small plant or two in line are no row) [m] (in [0.0, 100.0])
    row_max_angle: 20.0  # the rows run within this angle of the driving direction [deg] (in [0.0, 90.0])
    row_radius: 1.5  # rows are fitted to the crop voxels within this distance of the newest cloud's centre (ground plane) and judge only the plants within it (odometry drifts: rows are straight only locally) [m] (in [0.1, 1000.0])
    row_heading_distance: 0.5  # the driving direction (the rows' direction) is the chord of the map's centre over its last this much travel; rows are unknown before [m] (in [0.05, 100.0])

/**:
  ros__parameters:
    qos.input_depth: 5  # queue depth of sensor inputs (clouds, images, camera infos) (in [1, 10000])
    qos.state_depth: 50  # queue depth of the odometry and IMU inputs: small messages at 50-200 Hz, a deep queue keeps them through a busy moment (a lost odometry sample can cost a scan) (in [1, 10000])
    qos.depth: 10  # queue depth of outputs and of inputs from other weedseg nodes (in [1, 10000])
    qos.newest_only: true  # heavy inputs (the integrated and coloured clouds and their images) keep only the newest message while the node is busy, so latency cannot grow; each message skipped so is counted (drops skipped_while_busy)
    diagnostics.log_throttle: 5.0  # minimum interval between two log lines of the same drop reason [s] (in [0.0, 3600.0])
    diagnostics.stale_after: 3.0  # an input silent for this long makes the status WARN [s] (in [0.1, 3600.0])
