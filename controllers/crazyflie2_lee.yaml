# Crazyflie 2.1, geometric SE(3) controller (Lee et al. 2010). Gains are mass- and
# inertia-normalised (see viper_sim/control/geometric.py): kx ~ wn^2, kv ~ 2 zeta wn.
airframe: crazyflie2
controller: lee
source: chosen for this model (position wn 4 rad/s, attitude wn 28 rad/s); tune with viper-sim tune
rates_hz:
  control: 500
position:
  kx: [16.0, 16.0, 16.0]       # 1/s^2
  kv: [8.0, 8.0, 8.0]          # 1/s
  ki: [0.0, 0.0, 2.0]          # 1/s^3 (z only: holds height against mass error)
  i_limit: [0.5, 0.5, 0.5]     # m s
  tilt_limit_deg: 30.0
attitude:
  kR: [800.0, 800.0, 200.0]    # 1/s^2
  kOmega: [50.0, 50.0, 25.0]   # 1/s
