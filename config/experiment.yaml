# The FANUC-like experiment of the paper's Section VII, as ROS 2 parameters.
# One section per node; values every node shares under /**. These are the code's defaults
# (cbf_safety/parameters.py); test/test_parameters.py checks that the two agree.
#   ros2 launch cbf_safety experiment.launch.py
#   cbf_safety replay bags/walk_around --params config/experiment.yaml
/**:
  ros__parameters:
    robot_description: ''     # URDF path; '' = the bundled fanuc_cr15ia_like.urdf
    delay: 0.1                # command delay tau [s] (FANUC's servo configuration assumes 0.1 s)

obstacle_tracker:
  ros__parameters:
    input_topics: ['/vicon/box/box']   # vicon_bridge: TransformStamped, world frame, metres
    input_radii: [0.05]       # [m] one, or one per input_topics (the box corner)
    pose_array_topics: ['']   # PoseArray body keypoints (e.g. /poses), [''] = none
    pose_array_radii: [0.12, 0.2, 0.07, 0.07, 0.08, 0.08]  # [m] per keypoint: head, torso,
                              # elbows, hands (bags/person_*); beyond the list: the largest
    marker_array_topics: ['']  # MarkerArray body tracks (id = body*100 + joint), [''] = none
    marker_array_radii: [0.1]  # [m] per joint index (id % 100); beyond the list: the largest
    window: 13                # Savitzky-Golay window [samples] (0.13 s at 100 Hz)
    polyorder: 2
    sample_period: 0.01       # mocap at 100 Hz, as in the paper
    stale_timeout: 0.2        # [s], longer than the occlusion bursts of the bags
    max_speed: 3.0            # [m/s]; larger jumps are rejected
    workspace_radius: 5.0     # [m]

delay_predictor:
  ros__parameters:
    predict_acceleration: true   # 1/2 a tau^2 term: measured to keep 1-2 cm more distance

nominal_trajectory:
  ros__parameters:
    line_start: [0.8, -0.4, 0.5]   # [m], in front of the robot, flange pointing down
    line_end: [0.8, 0.4, 0.5]
    speed: 0.25               # [m/s], a collaborative speed
    kp: 25.0                  # [1/s^2]
    kd: 10.0                  # [1/s]
    wait_error: 0.05          # [m] the reference waits when the flange is held back this far
    task_frame: tool0

safety_filter:
  ros__parameters:
    gamma: 5.0                # [1/s]
    a_max: 3.0                # [m/s^2]
    control_points: [upper_arm_mid, elbow, forearm_mid, wrist, flange]
    control_point_radii: [0.12, 0.12, 0.1, 0.1, 0.08]   # [m]
    capsule_starts: [upper_arm_mid, elbow, forearm_mid, wrist]   # link capsules between
    capsule_ends: [elbow, forearm_mid, wrist, flange]             # control points; [''] = none
    capsule_radii: [0.12, 0.1, 0.1, 0.08]   # [m]
    limb_starts: [-1]         # a person's limbs: capsules between keypoint indices; [-1] =
    limb_ends: [-1]           # none (the bundled person's arms: config/person_limbs.yaml)
    limb_radii: [0.0]         # [m] per limb, floored at obstacle_radius
    obstacle_radius: 0.05     # [m], the tracked box corner
    safety_margin: 0.05       # [m], inside the filter only
    max_joint_velocity: [2.0]        # [rad/s], one value or one per joint
    max_joint_acceleration: [8.0]    # [rad/s^2]
    rate: 125.0               # [Hz], Stream Motion's 8 ms cycle
    obstacle_timeout: 0.25    # [s]
    task_frame: tool0
    qp_solver: proxqp         # or daqp: exact and ~2x faster (cbf_safety bench)
    input_log: ''             # JSON-lines journal of the supervisor's inputs (exact replay)
    nominal_input: task       # or joint_trajectory / joint_positions (MoveIt Servo's outputs)
    method: cbf               # or ssm: ISO/TS 15066 speed and separation monitoring (README)
    ssm_sensing_latency: 0.01     # [s] T_r = this + 1/rate + delay; T_s = v_max / a_max
    ssm_intrusion_distance: 0.0   # [m] C (ISO 13855; the keypoints' spheres cover the body)
    ssm_human_uncertainty: 0.02   # [m] Z_d
    ssm_robot_uncertainty: 0.01   # [m] Z_r
    ssm_human_speed: 1.6          # [m/s] v_h (ISO 13855 K)
    ssm_human_speed_near: 2.0     # [m/s] v_h within ssm_near_distance
    ssm_near_distance: 0.5        # [m]
    joint_target_stiffness: 25.0  # [1/s^2] PD law to a streamed joint target
    joint_target_damping: 10.0    # [1/s]
    controller_topic: forward_position_controller/commands  # ros2_control, '' for none
    controller_joints: ['']   # the controller's joint order; [''] = the URDF's
    realtime_priority: 50     # SCHED_FIFO of the process; 0 = the ordinary scheduler

robot_driver_sim:
  ros__parameters:
    rate: 125.0               # [Hz] of /joint_states
    initial_positions: [-0.463648, 0.414274, -0.544415, 0.0, -0.612107, 0.463648]  # [rad]
    realtime_priority: 50     # SCHED_FIFO of the process; 0 = the ordinary scheduler

bag_player:
  ros__parameters:
    bag: ''
    rate_factor: 1.0
    loop: false
    start_offset: 0.0
    publish_clock: false
    min_subscribers: 1        # e.g. 2: the tracker and a recorder, so nothing is missed

bag_recorder:
  ros__parameters:
    output: ''
    topics: ['']
