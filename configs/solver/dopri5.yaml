# Adaptive Dormand-Prince (torchdiffeq "dopri5"), output on the N-node grid.
method: dopri5
n_nodes: 201
rtol: 1.0e-9
atol: 1.0e-11
segments: null
tol: null
max_newton: 30
model: auto        # auto: the scene and rest shape choose (planar | spatial); spatial forces the spatial model
