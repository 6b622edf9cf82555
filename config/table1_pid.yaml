# 0.004016/0.002921 kg m^2, 39.21 N m/rad rig (from table1_slow_rrc.yaml) with the optimal PID ('pid', I-PD on omega_M):
# gains written by srrc-design --tune-pid: the minimum of the stated cost of srrc_ros.core.tuning
# over the nominal and the 8 +-20 % (J_M0, J_L, K_s) corner plants (cost 38.6365).
/**:
  ros__parameters:
    rig:
      J_M0: 0.004016
      J_L: 0.002921
      K_s: 39.21
      T_M_max: 3.84
      T_s: 0.001
    control:
      type: pid
      pid:
        K_p: 0.591933
        K_i: 20.847
        K_d: -0.000705217
        b: 0.0
        T_f: 0.002
/**/drive:
  ros__parameters:
    duration: 1.0
    delay_samples: 1
/**/speed_controller:
  ros__parameters:
    reference:
      type: step
      start: 0.0
      amplitude: 10.0
/**/disturbance_injector:
  ros__parameters:
    disturbance:
      type: step
      start: 0.5
      amplitude: 2.0
