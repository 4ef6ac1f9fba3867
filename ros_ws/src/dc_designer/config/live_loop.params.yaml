# Parameters of the live loop (launch/live_loop.launch.py): the paper's example plant in
# lockstep, a conservative initial gain, and the data-conforming designer (gamma = 10).
# Matrices are flat row-major lists of doubles; write doubles with a decimal point.
dc_plant:
  ros__parameters:
    model: paper_example
    seed: 0
    dt: 0.1
    mode: lockstep
    rate_hz: 100.0
    input_timeout_s: 1.0
    divergence_bound: 100.0
    on_divergence: halt
    wait_for_designer: true
    W: [0.2, 0.0, 0.0, 0.1]
    # CPU pinning (every node takes it; read-only, integers): e.g. plant and controller
    # cpu_affinity: [1] and the designer [0] keep the solver off the loop's CPU (README,
    # Speed). Left unset here: the right CPUs depend on the machine.
    # cpu_affinity: [1]

dc_controller:
  ros__parameters:
    n_x: 2
    n_u: 1
    # Damps x2 only: stable in 500 of 500 simulated 500-step trials of the paper example
    # (dc_plant.simulation, seed 0), median cost 10.0; a redesign replaces it.
    K: [0.0, -1.0]
    V: [0.05]
    seed: 1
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
    relax: none
    window: 0
    min_samples: 50
    # '' = $ROS_HOME/dc_designer (~/.ros/dc_designer): dataset.npz, design_NNNN.json,
    # latest.json; the data set is reloaded from there after a restart.
    output_dir: ''
    persist_every: 500
    auto_redesign_period_s: 0.0
    # Recorded states and inputs beyond these magnitudes are refused and counted.
    state_bound: 1000000.0
    input_bound: 1000000.0
    # 'simulate': publish a design only through the trust-region acceptance test on the
    # model (dc_designer.acceptance): rollouts x horizon steps from the newest states.
    accept: none
    accept_rollouts: 64
    accept_horizon: 1000
    # rclpy executor of the recorder: 'single' or 'events'.
    executor: single
