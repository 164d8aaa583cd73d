# PX4-class x500 (1.3 kg), geometric SE(3) controller; mass/inertia-normalised gains.
airframe: x500
controller: lee
source: chosen for this model (position wn 2.5 rad/s, attitude wn 14 rad/s)
rates_hz:
  control: 500
position:
  kx: [6.0, 6.0, 6.0]
  kv: [4.5, 4.5, 4.5]
  ki: [0.0, 0.0, 0.5]
  i_limit: [0.2, 0.2, 0.2]
  tilt_limit_deg: 35.0
attitude:
  kR: [200.0, 200.0, 60.0]
  kOmega: [25.0, 25.0, 12.0]
