# Parameters of the live loop: what `ros2 launch dc_designer live_loop.launch.py` starts and
# what `make demo` runs and measures (the demo reads this file from the install). The paper's
# example plant in lockstep from x0 = 0 under K0 = 0, restarted from x0 when it diverges; the
# data-conforming designer (gamma = 10) with the soft relaxation and the acceptance test on
# the newest 2000 pairs (docs/results/live_demo.md). Every parameter: docs/interfaces.md.
# Matrices are flat row-major lists of doubles; write doubles with a decimal point.
dc_plant:
  ros__parameters:
    model: paper_example
    seed: 1
    dt: 0.1
    mode: lockstep
    rate_hz: 100.0
    input_timeout_s: 1.0
    divergence_bound: 100.0
    on_divergence: reset
    wait_for_designer: true
    W: [0.2, 0.0, 0.0, 0.1]
    # CPU pinning (every node takes it; read-only, integers): e.g. plant and controller
    # cpu_affinity: [1] and the designer [0] keep the solver off the loop's CPU
    # (docs/results/speed.md). Left unset here: the right CPUs depend on the machine.
    # cpu_affinity: [1]

dc_controller:
  ros__parameters:
    n_x: 2
    n_u: 1
    # No feedback at the start: the first redesign's data are the open loop's.
    K: [0.0, 0.0]
    V: [0.05]
    seed: 2
    gain_bound: 1000.0

dc_designer:
  ros__parameters:
    model: paper_example
    formulation: dc
    gamma: 10.0
    # The paper's weights (the model's defaults), spelt out to be edited.
    Q: [1.0, 0.0, 0.0, 0.5]
    R: [1.0]
    V: [0.05]
    W: [0.2, 0.0, 0.0, 0.1]
    variant: paper
    # The paper example admits no strict gain ('none' answers infeasible): the soft
    # relaxation designs one, uncertified. The acceptance test takes only a step that does
    # better than the gain in force in rollouts on the model, and validates it on 300 fresh
    # ones; it is published only when their 95 % bound on the divergence probability is at
    # most max_divergence (0 of 300 diverged gives 0.0099).
    relax: soft
    accept: simulate
    accept_rollouts: 300
    accept_horizon: 1000
    max_divergence: 0.02
    # true would also publish a gain with neither a certificate nor a passing validation.
    publish_unproven: false
    # 'approve': a redesign proposes on /dc_designer/proposal; /dc_designer/approve publishes.
    publish: auto
    window: 2000
    min_samples: 20
    # '' = $ROS_HOME/dc_designer (~/.ros/dc_designer): dataset.npz, design_NNNN.json,
    # latest.json; the data set is reloaded from there after a restart.
    output_dir: ''
    persist_every: 500
    export_bag_on_persist: false
    auto_redesign_period_s: 0.0
    # Recorded states and inputs beyond these magnitudes are refused and counted.
    state_bound: 1000000.0
    input_bound: 1000000.0
    # rclpy executor of the recorder: 'events' keeps up with a full-speed lockstep loop.
    executor: events
