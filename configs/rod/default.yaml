# The rod by its softness eta (the default).
eta: 10.0          # rho*A*g/(E*I) in 1/m^3; ignored when rod.si is set
length: null       # the rod length (m; train: in the target's units) when known. null: train takes a generated
                   # target's own and estimates it for files and images; simulate uses 1
theta0: 0.0        # clamp angle (rad from +x); train takes it from the target
origin: [0.0, 0.0]
si: null           # {youngs_modulus, density, radius | (area, second_moment), g}: eta from SI units
eta_uncertainty: 0.05  # relative half-width u of the interval eta (1 +- u) that train's sensitivity (metrics.json)
                       # and tolerance report cover; null: 0 (the nominal eta alone)
