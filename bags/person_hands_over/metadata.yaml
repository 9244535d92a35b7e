rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 30003902000
  starting_time:
    nanoseconds_since_epoch: 1700000000003116000
  message_count: 2935
  topics_with_message_count:
    - topic_metadata:
        name: /poses
        type: geometry_msgs/msg/PoseArray
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 10
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0
      message_count: 2935
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
    - person_hands_over.mcap
  files:
    - path: person_hands_over.mcap
      starting_time:
        nanoseconds_since_epoch: 1700000000003116000
      duration:
        nanoseconds: 30003902000
      message_count: 2935
  custom_data: null
  ros_distro: jazzy
