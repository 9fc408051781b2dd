# dualstage_ros: configuration of the timer loop (dualstage run --mode realtime) at 500 Hz, for
# three separate processes (trajectory, controller, stage over DDS). The same file runs lockstep
# and dualstage simulate (its deterministic prediction). Differences from config/dualstage.yaml
# (docs/controller.md, "Realtime configurations"):
#   control_rate_hz = 500, lambda_end = p_end = 200 rad/s (lambda*dt = 0.4 rad/sample),
#     observer.q_cutoff_hz = 50 (2*pi*q*dt = 0.63).
#   stability_delay_periods = 0.1: the check covers an input delay of 0 .. 0.1 periods (200 us)
#     with b +-30 %; the largest stable lambda_end = p_end there is 252 rad/s (margin 1.26 in
#     gain; 250 rad/s, the lockstep value of docs/controller.md, has no margin with a delay).
#   horizon_periods = 3: each command carries the next 3 periods of input, so an answer that misses
#     its period (DDS latency p99 1.3 ms here) or a late tick of up to 4 ms applies the planned
#     input. Trajectory lead_periods = 10: the reference is published 20 ms ahead (a descheduled
#     trajectory process stays off the critical path).
#   stage_simulator delay.*: none (an answer within its period drives that period).
# Lockstep / simulate: max |e| 27 um on the 5 mm move, fine stage within 14 um of neutral.

/**:
  ros__parameters:
    control_rate_hz: 500.0  # control rate of the whole loop (docs/simulation.md); a finite value in [1, 1e+06] [Hz]
    nominal:
      coarse:
        a: 2.146  # viscous pole B_e/J_e of the stage; a finite value > 0 [1/s]
        b: 10.93  # acceleration at full normalized input p*T/J_e; a finite value > 0 [m/s^2]
      fine:
        a: 2.695  # viscous pole B_e/J_e of the stage; a finite value > 0 [1/s]
        b: 40.97  # acceleration at full normalized input p*T/J_e; a finite value > 0 [m/s^2]
    limits:
      travel:
        min_m: -0.1  # lower soft travel limit of the coarse stage and the end point; a finite value [m]
        max_m: 0.1  # upper soft travel limit of the coarse stage and the end point; a finite value [m]
        margin_m: 0.001  # tolerance of the measured-position check beyond the limits (the coarse stage sits up to the fine stroke off the end point, and may overshoot a target on the limit); a finite value in [0, 1] [m]
        max_speed_mps: 10.0  # largest plausible measured coarse speed |y1(k) - y1(k-1)| / dt (the reference stays below alpha b1/a1 = 4.6 m/s): beyond it the measurement is not believed (safe stop); a finite value > 0 [m/s]
      following_error:
        moving_m: 0.002  # end-point following-error window while the reference moves (and for settle_s after); a finite value > 0 [m]
        rest_m: 0.002  # end-point following-error window with the reference at rest (after settle_s, once the error has stayed within it for settle_s); a finite value > 0 [m]
        coarse_m: 0.0  # coarse-stage window on |r - y1| (what the fine stage must absorb): set below the fine stroke to trip before the fine stage reaches its stop; 0 = off; a finite value >= 0 [m]
        time_s: 0.0004  # time the error must stay beyond a window before the trip (0 = first sample); a finite value in [0, 10] [s]
        settle_s: 0.1  # time after the reference stops during which the moving window still applies; a finite value in [0, 60] [s]
        enabled: true  # trip on a following error; true or false
      loop_health:
        window: 500  # sliding window of control periods the fraction is taken over; an integer in [10, 1e+06]
        max_fraction: 0.5  # largest fraction of missed or overrun periods in the window before the trip; a finite value in (0, 1]
        enabled: true  # trip on a broken real-time loop (realtime only); true or false
      stop:
        mode: quick_stop  # safe stop: brake and hold the coarse stage, hold the fine stage at neutral; or zero input; one of 'quick_stop', 'zero'
        coarse_kd: 20.0  # quick stop: coarse brake gain on the coarse velocity; a finite value in [0, 10000] [s/m]
        coarse_kp: 1000.0  # quick stop: coarse stiffness toward the hold position (where the stop began; only where the position is trusted: the controller's stops); a finite value in [0, 1e+07] [1/m]
        fine_kp: 1000.0  # quick stop: fine-stage stiffness toward neutral; a finite value in [0, 1e+07] [1/m]
        fine_kd: 7.0  # quick stop: fine-stage damping on the fine velocity; a finite value in [0, 10000] [s/m]
      max_samples: 1000000  # largest number of samples (duration x rate; x plants for a sweep) of an offline run (simulate, sweep: ~1 kB each in memory); an integer in [1, 1e+08]
      max_recorded_samples: 20000000  # largest number of samples of a recorded run (dualstage run: the bag streams to disk, the report loads ~0.2 kB per sample); an integer in [1, 1e+09]

trajectory_generator:
  ros__parameters:
    lead_periods: 10  # realtime: publish each sample this many control periods ahead of its time (>= horizon_periods: the command's planned pairs carry the reference's feedforward); node-only (trajectory_generator); an integer in [1, 32]
    alpha: 0.9  # derating of the input bound for the reference: |u| <= alpha (1 = time-optimal); a finite value in (0, 1]
    start_position_m: 0.0  # reference position at rest before the first move; a finite value [m]
    targets_m: [0.005]  # targets reached one after the other (each rest-to-rest); a list of finite values [m]
    dwell_s: 0.0  # rest between consecutive queued moves; a finite value >= 0 [s]

pcsmc_controller:
  ros__parameters:
    lambda_coarse: 100.0  # coarse sliding-surface bandwidth lambda_1; a finite value in (0, 100000] [rad/s]
    p_coarse: 100.0  # coarse reaching gain P_1; a finite value in (0, 100000] [rad/s]
    lambda_end: 200.0  # end-point sliding-surface bandwidth lambda; a finite value in (0, 100000] [rad/s]
    p_end: 200.0  # end-point reaching gain P; a finite value in (0, 100000] [rad/s]
    mode: dual  # controller structure; one of 'dual', 'coarse_only'
    velocity_source: auto  # velocity used by the controller: measured if present, measured (required) or estimated; one of 'auto', 'measured', 'estimated'
    gain_design: continuous  # continuous: the gains of eq 26 as printed (K = lambda P, lambda + P); discrete: equivalent gains that put the sampled closed-loop poles at exp(-lambda dt), exp(-P dt); one of 'continuous', 'discrete'
    on_unstable: error  # gains outside the discrete-time stability bound: refuse, warn loudly, or accept; one of 'error', 'warn', 'ignore'
    stability_gain_tolerance: 0.3  # relative error of the plant gains b_j the stability check must tolerate (checked at b_j * (1 +- tol), both stages); a finite value in [0, 0.9]
    stability_delay_periods: 0.1  # input delay the stability check assumes, in control periods: 0 = the command of sample k applied from t_k (lockstep), 1 = from t_k+1; fractional = computation/transport latency; a finite value in [0, 4]
    horizon_periods: 3  # periods of input each command carries: the command pair + planned pairs (feedback held, reference feedforward) the stage applies when the next answer is late; 1 = [u1, u2] only; an integer in [1, 32]
    observer:
      enabled: true  # compensate the estimated perturbation Psi_hat (eq 27); true or false
      q_cutoff_hz: 50.0  # corner frequency of each first-order section of the observer low-pass Q(s); a finite value in (0, 100000] [Hz]
      q_order: 1  # number of cascaded first-order sections of Q(s); 0 = none; an integer in [0, 4]
    null_motion:
      enabled: true  # add the dynamically consistent null motion u_n (eq 29); true or false
      kp: 3500.0  # null-motion stiffness on the fine position; a finite value in [0, 1e+09] [1/m]
      kd: 23.0  # null-motion damping on the fine velocity; a finite value in [0, 1e+07] [s/m]
      y2_ref_m: 0.0  # neutral position of the fine stage (relative to the carriage); a finite value in [-1, 1] [m]

stage_simulator:
  ros__parameters:
    coarse:
      a: 2.146  # viscous pole B_e/J_e of the stage; a finite value > 0 [1/s]
      b: 10.93  # acceleration at full normalized input p*T/J_e; a finite value > 0 [m/s^2]
    fine:
      a: 2.695  # viscous pole B_e/J_e of the stage; a finite value > 0 [1/s]
      b: 40.97  # acceleration at full normalized input p*T/J_e; a finite value > 0 [m/s^2]
    fine_stroke_m: 0.0005  # fine stage stroke: hard stops at +-fine_stroke_m relative to the carriage; a finite value in (0, 1] [m]
    y1_initial_m: 0.0  # initial coarse position; a finite value in [-1000, 1000] [m]
    y2_initial_m: 0.0  # initial fine position relative to the carriage; a finite value in [-1, 1] [m]
    substeps: 2  # integration sub-steps per control period (nonlinear terms per sub-step); an integer in [1, 1000]
    perturbation:
      enabled: true  # apply the perturbation set (false: ideal plant); true or false
      coarse:
        friction:
          coulomb: 0.03  # Coulomb friction level F_c (normalized input); a finite value in [0, 1]
          stribeck: 0.0  # extra break-away (static) friction F_s above Coulomb at zero velocity; 0 = no Stribeck; a finite value in [0, 1]
          stribeck_velocity_mps: 0.0005  # Stribeck velocity v_s of the exp(-(v/v_s)^2) decay; a finite value > 0 [m/s]
          viscous: 0.05  # viscous friction k_v beyond the nominal damping a (normalized input per m/s); a finite value in [0, 1000] [s/m]
        step:
          amplitude: 0.04  # step amplitude A_s (normalized input); a finite value in [-1, 1]
          time_s: 0.02  # time the step starts t_s; a finite value >= 0 [s]
          duration_s: 0.0  # how long the step lasts T_s; 0 = for ever (a plain step); a finite value >= 0 [s]
        sine:
          amplitude: 0.02  # sine amplitude A_w (normalized input); a finite value in [-1, 1]
          frequency_hz: 15.0  # sine frequency f_w; a finite value in [0, 1e+06] [Hz]
          phase_rad: 0.0  # sine phase phi_w at t = 0; a finite value in [-1000, 1000] [rad]
      fine:
        friction:
          coulomb: 0.02  # Coulomb friction level F_c (normalized input); a finite value in [0, 1]
          stribeck: 0.0  # extra break-away (static) friction F_s above Coulomb at zero velocity; 0 = no Stribeck; a finite value in [0, 1]
          stribeck_velocity_mps: 0.0005  # Stribeck velocity v_s of the exp(-(v/v_s)^2) decay; a finite value > 0 [m/s]
          viscous: 0.05  # viscous friction k_v beyond the nominal damping a (normalized input per m/s); a finite value in [0, 1000] [s/m]
        step:
          amplitude: -0.08  # step amplitude A_s (normalized input); a finite value in [-1, 1]
          time_s: 0.03  # time the step starts t_s; a finite value >= 0 [s]
          duration_s: 0.0  # how long the step lasts T_s; 0 = for ever (a plain step); a finite value >= 0 [s]
        sine:
          amplitude: 0.05  # sine amplitude A_w (normalized input); a finite value in [-1, 1]
          frequency_hz: 10.0  # sine frequency f_w; a finite value in [0, 1e+06] [Hz]
          phase_rad: 0.0  # sine phase phi_w at t = 0; a finite value in [-1000, 1000] [rad]
    encoder:
      resolution_m: 0.0  # position quantization step of both encoders; 0 = ideal; a finite value in [0, 0.01] [m]
      noise_std_m: 0.0  # standard deviation of Gaussian position noise; 0 = none; a finite value in [0, 0.01] [m]
      velocity: true  # the measurement carries velocities (false: position-only hardware, v = None); true or false
      velocity_noise_std_mps: 0.0  # standard deviation of Gaussian velocity noise; a finite value in [0, 10] [m/s]
      seed: 0  # seed of the measurement noise; an integer in [0, 9.22337e+18]
    delay:
      periods: 0  # input delay of the stage: the command answering sample k drives period k + periods (0 = the period of its sample, lockstep; 1 = a drive latching at its next cycle); an integer in [0, 4]
      late_tick_probability: 0.0  # offline prediction (dualstage simulate): probability that a tick is late; a finite value in [0, 1]
      late_tick_periods: 3  # offline prediction: periods a late tick integrates before the next sample is taken; an integer in [2, 50]
      seed: 0  # seed of the late-tick model; an integer in [0, 2.14748e+09]

dualstage:
  ros__parameters:
    duration_s: 0.0  # simulated duration (0 = end of the reference + tail_s); a finite value in [0, 3600] [s]
    tail_s: 0.1  # time simulated after the reference ends when duration_s = 0; a finite value >= 0 [s]
    settle_tolerance_m: 1.0e-06  # end-point error band for the settle time; a finite value > 0 [m]
    reference: time_optimal  # reference shape: the time-optimal profile, or a step to the first target at t=0; one of 'time_optimal', 'step'
