# Template for a ros2_control robot (robot.launch.py): a two-joint arm whose
# forward_command_controller "arm_effort_controller" takes one effort per joint.
# State x = [q_joint1, q_joint2, qdot_joint1, qdot_joint2] (n_x = 4), input u = the two
# efforts (n_u = 2). Edit the names, sizes and weights for your robot.
dc_bridge:
  ros__parameters:
    joints: [joint1, joint2]
    fields: [position, velocity]
    command_joints: [joint1, joint2]
    command_controller: arm_effort_controller
    joint_state_topic: /joint_states
    # Below the joint_state_broadcaster's rate: a period without a new joint state is a gap.
    rate_hz: 100.0
    state_bound: 1000.0
    input_bound: 100.0
dc_controller:
  ros__parameters:
    n_x: 4
    n_u: 2
    # Start from zero feedback: u = v, the exploration noise (keep it small on hardware).
    K: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    V: [0.01, 0.01]
    gain_bound: 100.0
    state_bound: 1000.0
dc_designer:
  ros__parameters:
    # No plant equations: the design uses a model fitted to the recorded transitions.
    vertices: learned
    Q: [1.0, 1.0, 0.1, 0.1]
    R: [1.0, 1.0]
    V: [0.01, 0.01]
    formulation: dc
    gamma: 10.0
    relax: soft
    # An operator approves each gain before it reaches the motors.
    publish: approve
    # The bridge reports in effort the command the robot holds on each step.
    state_effort: applied
    window: 5000
    min_samples: 500
    output_dir: ''
    persist_every: 500
    state_bound: 1000.0
    input_bound: 100.0
