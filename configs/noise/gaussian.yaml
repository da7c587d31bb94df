# Measurement effects applied to the target (rodnet.targets.measure); the default for the random target.
sigma: 0.001      # per-axis Gaussian noise (m)
known_sigma: true # whether the design is told sigma (false: it estimates sigma from the fit residuals)
quantize: null    # pixel size (m) to round the points to, or null
rotate: 0.0       # rad: turns the true shape about the clamp (theta0 turns with it)
