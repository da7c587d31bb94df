# @package _global_
# Self-weight plus a dead point load at the tip (fx, fy, fz in units of rho*A*g, i.e. metres of rod weight):
# effects.1.fy=-0.5 changes it.
effects:
  - {name: gravity}
  - {name: tip_force, fx: 0.0, fy: -0.3, fz: 0.0}
