# A 1 m rubber rod of 2 mm radius (E = 1 MPa, rho = 1100 kg/m^3): eta*L^3 ~ 1e4, a very soft rod
# (simulate with solver.n_nodes=1001).
defaults:
  - default
  - _self_
length: 1.0
si: {youngs_modulus: 1.0e6, density: 1100.0, radius: 2.0e-3, g: 9.80665}
