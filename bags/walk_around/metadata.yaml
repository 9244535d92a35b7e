rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 49998231000
  files:
  - duration:
      nanoseconds: 49998231000
    message_count: 4918
    path: walk_around.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000004069000
  message_count: 4918
  relative_file_paths:
  - walk_around.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1700000000004069000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 4918
    topic_metadata:
      name: /vicon/box/box
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: geometry_msgs/msg/TransformStamped
      type_description_hash: 
        RIHS01_0a241f87d04668d94099cbb5ba11691d5ad32c2f29682e4eb5653424bd275206
  version: 9
