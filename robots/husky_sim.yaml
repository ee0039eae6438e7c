# The robot profile of the simulated Husky with its VLP-16 (what `drift-data simulate`
# drives). Every stage reads these through params.yaml's `robot: husky_sim`; write one
# for your own robot as robots/<name>.yaml and name it there (README "Running on your own
# bags"). A key set here must not be set again in a params.yaml section.
name: husky_sim

# --- topics and frames (extract, register)
lidar_topic: null        # PointCloud2 or packet topic; null auto-detects (densest, names like velodyne/points/lidar)
odom_topic: null         # nav_msgs/Odometry or /tf; null auto-detects (Odometry first, else TF)
odom_frame: odom         # parent of the motion edge when motion comes from TF
base_frame: base_link    # the robot's body frame
lidar_frame: null        # null: the scans' header frame

# --- the LiDAR (extract's packet decoding; register and map)
lidar_model: null        # Velodyne packets: VLP16, VLP32C, HDL32E, VLS128 ...; null reads it from the packets
calibration: null        # Velodyne calibration YAML; null takes velodyne-decoder's for the model
sensor_metadata: null    # Ouster metadata JSON; null reads the bag's metadata topic
lidar_min_range_m: 1.0   # nearer returns are the robot's own body

# --- motion (register)
odometry: wheel          # wheel: the log's odometry or TF; lidar: KISS-ICP on the scans (no odometry in the log)

# --- body (map, labels, metrics, training)
footprint_radius_m: 0.35 # Husky half-width: the floor of the map's inflation
collision_radius_m: 0.3  # a plan collides where an obstacle point lies within this (DESIGN §7)
height_band_m: [0.2, 1.5] # above the local ground: what the robot can hit
