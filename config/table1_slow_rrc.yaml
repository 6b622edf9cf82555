# The paper's rig (Hori, Sawada, Chun, Table I) with its slow resonance ratio controller.
# Command response: omega_ref = 10 rad/s at t = 0; disturbance response: 2 N m from the
# load-side motor at t = 0.5 s (Fig. 9 runs the two separately; here they follow each other).
/**:
  ros__parameters:
    rig:
      J_M0: 4.016e-3      # motor inertia [kg m^2]
      J_L: 2.921e-3       # load inertia [kg m^2]
      K_s: 39.21          # shaft stiffness [N m/rad]
      T_M_max: 3.84       # motor torque limit [N m]
      T_s: 0.001          # control period [s]
    control:
      K: 2.368            # R/R0 (Table I)
      T_q: auto           # eq. 15 gives omega_q = 1.67 omega_a (Table I: 1.7)
      K_p: 0.535          # Table I
      K_i: 17.71          # Table I
      b: 0.0              # I-P, as in the experiments
/**/drive:
  ros__parameters:
    duration: 1.0
/**/speed_controller:
  ros__parameters:
    reference: {type: step, start: 0.0, amplitude: 10.0}
/**/disturbance_injector:
  ros__parameters:
    disturbance: {type: step, start: 0.5, amplitude: 2.0}
