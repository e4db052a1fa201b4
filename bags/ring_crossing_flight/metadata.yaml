rosbag2_bagfile_information:
  version: 8
  storage_identifier: mcap
  duration:
    nanoseconds: 5978188809
  starting_time:
    nanoseconds_since_epoch: 1797863012519158985
  message_count: 1338
  topics_with_message_count:
  - topic_metadata:
      name: /cloud
      type: sensor_msgs/msg/PointCloud2
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 2\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5
    message_count: 186
  - topic_metadata:
      name: /odom
      type: nav_msgs/msg/Odometry
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 2\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
    message_count: 371
  - topic_metadata:
      name: /waypoints
      type: nav_msgs/msg/Path
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 1\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b
    message_count: 20
  - topic_metadata:
      name: /cmd_vel
      type: geometry_msgs/msg/TwistStamped
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64
    message_count: 370
  - topic_metadata:
      name: /clock
      type: rosgraph_msgs/msg/Clock
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
    message_count: 371
  - topic_metadata:
      name: /sim_bridge/episode
      type: std_msgs/msg/String
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 1\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
    message_count: 1
  - topic_metadata:
      name: /sim_bridge/obstacles
      type: visualization_msgs/msg/MarkerArray
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 1\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf
    message_count: 19
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - ring_crossing_flight_0.mcap
  files:
  - path: ring_crossing_flight_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1797863012519158985
    duration:
      nanoseconds: 5978188809
    message_count: 1338
  custom_data: {}
  ros_distro: jazzy
