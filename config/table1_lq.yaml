# The paper's rig (Hori, Sawada, Chun, Table I) with LQ state feedback and integral action ('lq'),
# observer on the motor encoder alone; weights by the default rule for a bandwidth omega_c = omega_a
# (slow RRC's 1/T_omega; core/controllers/lq.py, README "Choosing and tuning a controller").
# Same runs as table1_slow_rrc.yaml: omega_ref = 10 rad/s at t = 0, 2 N m load step at 0.5 s.
/**:
  ros__parameters:
    rig:
      J_M0: 4.016e-3      # motor inertia [kg m^2]
      J_L: 2.921e-3       # load inertia [kg m^2]
      K_s: 39.21          # shaft stiffness [N m/rad]
      T_M_max: 3.84       # motor torque limit [N m]
      T_s: 0.001          # control period [s]
    control:
      type: lq
      lq:
        sensors: motor    # motor_load with a load encoder: omega_L and theta_M - theta_L too
        bandwidth: auto   # omega_c = omega_a = sqrt(K_s/J_L)
        q_integral: 1.0   # x (J omega_c^2)^2
        q_speed: 3.0      # x (J omega_c)^2, on (omega_L - omega_ref)^2
        q_twist_rate: 1.0 # x (J omega_c)^2, on (omega_M - omega_L)^2
        observer_ratio: 4.0
        b: 0.0            # reference through the integral only, like the paper's I-P
/**/drive:
  ros__parameters:
    duration: 1.0
    delay_samples: 1      # lockstep: command k applied from tick k+1, as in realtime
/**/speed_controller:
  ros__parameters:
    reference: {type: step, start: 0.0, amplitude: 10.0}
/**/disturbance_injector:
  ros__parameters:
    disturbance: {type: step, start: 0.5, amplitude: 2.0}
