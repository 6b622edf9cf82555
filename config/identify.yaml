# Identification run (srrc-identify, srrc-tune): layer it after the rig's nominal file,
#   srrc-rig --params config/table1_slow_rrc.yaml --params config/identify.yaml --bag run1
#   srrc-identify run1
# A low-gain PI speed loop (no resonance ratio feedback: K = 1) ramps the rig to a working
# speed and holds it there, so the rig cannot run away and Coulomb friction keeps one sign;
# from t = 0.5 s the speed controller adds a periodic M-sequence torque to its output T_M'.
# Band: the M-sequence's spectrum is flat within 3 dB up to about 0.44 / bit_period (110 Hz),
# several times the Table I resonance (24 Hz) even with +/-30 % parameter errors; one period
# is (2^bits - 1) bit_period = 1.02 s, the frequency resolution 0.98 Hz. The first period is
# the transient, the next three are averaged. Peak torque about 1 N m, clear of 3.84 N m
# (srrc-identify rejects a run that saturates).
/**:
  ros__parameters:
    control:
      type: rrc           # the two-stage controller, whatever the nominal file runs
      feedback: motor     # the PI on motor speed (stable on any shaft)
      K: 1.0              # no resonance ratio feedback: T_M = T_M' (a plain PI)
      T_q: auto
      K_p: auto           # eq. 17 with T_omega below
      K_i: auto           # eq. 18
      T_omega: 0.1        # [s] speed loop ~10 rad/s, far below omega_a
      b: 0.0
/**/drive:
  ros__parameters:
    duration: 4.6         # 0.5 s ramp and settle + 4 periods of 1.02 s
/**/speed_controller:
  ros__parameters:
    reference: {type: ramp, start: 0.0, amplitude: 20.0, duration: 0.3}   # working speed [rad/s]
    excitation: {type: msequence, start: 0.5, amplitude: 0.5, bits: 8, bit_period: 0.004}
/**/disturbance_injector:
  ros__parameters:
    disturbance: {type: none}
