# @package _global_
# Self-weight plus a tendon pulling along the tip tangent (tension in units of rho*A*g; < 0 pulls): the
# load turns with the rod, so the solver switches to the paper's 3-unknown shooting. effects.1.tension=...
effects:
  - {name: gravity}
  - {name: tip_follower_force, tension: -0.2}
