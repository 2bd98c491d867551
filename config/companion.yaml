# Companion configuration: every key is optional; the defaults are the paper's Section 4.1.
# Unknown keys, wrong types and out-of-range values are rejected with the file and key named.
model: TFDE                 # K | T | TCDE | TFDE | TCDE+D | TFDE+D
state_estimator: kf         # none | kf
dt_s: 0.1                   # control period (s); the vehicle streams at 1/dt
known_friction_per_s: 0.5   # k_f, used only by model K
velocity_lead_s: 1.0        # velocity setpoints (ArduSub's GUIDED): v_sp = v̂ + u * lead (s)
exploration:
  steps: 20                 # random controls in the actuator box for the first E steps
  orbit_steps: 60           # then the MPC circles the goal for this many steps (0: straight in),
  orbit_radius_m: 3.0       # on this circle, chasing the point 45 deg ahead of its own bearing:
  orbit_lead_deg: 45.0      # the field shows in every direction (docs/identification.md)
  at_new_goal: unconfident  # orbit a later goal (mission item) again: never | always | unconfident
  confident_lr: 40.0        # unconfident: the family's LR is not this far above every other's
identification:
  every: 5                  # re-estimate every 5 steps (paper 4.1.4)
  zero_threshold: 0.01      # entries of Â, B̂ below this are set to 0
  window: 1000              # least squares on at most the last 1000 samples
  min_samples: 10           # samples needed before the first estimate
  max_condition: 1.0e+8     # a worse-conditioned window keeps the previous model
  ridge: 0.0                # > 0: ridge-regularised least squares (authors' fallback)
  disturbance_fit: joint    # joint: min over (A, B, p) at once | alternating: Algorithm 1 as printed
  residual_model: estimated # alternating only: eq 22 with Â, B̂ (paper) | known (authors' code)
  samples: observation      # window stores raw observations (no KF lock-in) | estimate (paper)
  method: trajectory        # trajectory: output error over the window (docs/identification.md)
                            # | paper: eq 19/21 + Algorithm 1/2 (or their joint form)
  apply_delay_steps: 5      # an update started at step n is applied at n + 5 (0: inside step n)
trajectory:                 # identification.method: trajectory (companion/nav/trajectory.py)
  kinematics: auto          # isotropic: velocity blocks a I, b I | diagonal: per axis | auto: chosen
  lag_s: [0.0, 0.1, 0.2, 0.3, 0.5]  # input-lag time constants the fit chooses among (0: no lag state)
  structure_penalty: 12.0   # LR an extra kinematic parameter (diagonal, lag) must buy
  structure_search: local   # local: the previous update's structure and its neighbours (the
                            # first update: all) | full: every structure, every update
  noise_model: ar2          # ar2: residual as an AR(2) process per block | white: white noise
  kinematics_lr: 16.0       # no field selected: the likeliest family's kinematics if its LR >= this
  families: [swirl, hcurrent, vcurrent, constant]
  threshold: 80.0           # LR a field needs against "no field" (calibrated on mismatched worlds,
                            # docs/identification.md)
  simpler_margin: 4.0       # LR a 3-parameter family needs beyond the constant field
  max_samples: 300          # fit the last 300 samples of the window
  full_every: 1             # compare all families on every k-th update (others: refit in use)
  full_window_every: 4      # once the window holds max_samples: all families and structures on
                            # every k-th update only (station keeping's steady state; 1: always)
  max_field_m_s2: 3.0       # an estimated |k| above this is not used
  min_field_m_s2: 0.05      # nor one below this (2.5 % of the input bound)
  min_width_m: 0.5          # nor a current narrower than this
  thrust:                   # the family chosen from the thrusters' outputs when the vehicle reports
                            # ATTITUDE and SERVO_OUTPUT_RAW (companion/nav/thrust.py)
    enabled: true           # false: always this fit's own statistics
    threshold: 35.0         # calibrated on the BlueROV2's no-field world (docs/identification.md)
    simpler_margin: 4.0     # LR a 3-parameter family needs beyond the constant field
    lags_s: [0.0, 0.05, 0.1, 0.2, 0.3]  # thruster time constants the no-field fit chooses among
    min_samples: 30         # fewer samples with the thrust: this fit's own selection
thrusters:                  # the vehicle's horizontal thrusters (vectored frame, motors 1-4)
  forward_max_n: 50.0       # one thruster's full forward / reverse thrust (T200 at 16 V:
  reverse_max_n: 40.2       #   5.1 / 4.1 kgf); a wrong scale is absorbed by the fit
  angle_deg: 45.0           # their angle to the vehicle's axis
kalman:
  observation_noise_std: [0.1, 0.1, 0.1, 0.1]
  process_noise_std: [0.01, 0.01, 0.05, 0.05]
  initial_std: [1.0, 1.0, 1.0, 1.0]
  predict_with_disturbance: true  # TCDE/TFDE: the KF prior includes dt * d̂(ŝ)
mpc:
  horizon: 20               # N0
  q_diag: [100, 100, 1, 1]
  r_diag: [0.1, 0.1]
  state_bound: [10, 10, 2, 2] # |x|, |y| (keep 10: the positions come from navigation.area), |v|
  input_bound: [2, 2]
  time_budget_s: 0.05
navigation:                 # where the vehicle may go and where it goes (local NED, metres)
  area:                     # the operating area: the MPC's position box, in world coordinates
    north: [-10, 10]
    east: [-10, 10]
  goal: [0, 0]              # go to and hold (north, east); --goal N,E overrides; inside the area
  legs:                     # mission legs (companion.nav.guidance); a goal alone keeps the paper's cost
    follow: true            # follow the line from the previous waypoint (false: each item as a goal)
    speed_m_s: 1.0          # leg speed: ArduSub's WPNAV_SPEED default (ArduSub/Parameters.h)
    lookahead_m: 0.0        # the carrot starts this far ahead of the vehicle's projection
    convergence_s: 1.0      # the reference approaches the line with this time constant (0: at once)
    orbit: false            # no exploration orbit on a leg: the mission's turns excite the field
