# Fixed-grid RK4 (torchdiffeq "rk4"): one step per grid interval.
method: rk4
n_nodes: 201      # grid nodes N over [0, S]
segments: null    # shooting segments; null picks them from eta*S^3 and N
tol: null         # residual tolerance; null: 1e-10 (float64) or 1e-6 (float32)
max_newton: 30
model: auto        # auto: the scene and rest shape choose (planar | spatial); spatial forces the spatial model
