# The rod by its softness eta (the default).
eta: 10.0          # rho*A*g/(E*I) in 1/m^3; ignored when rod.si is set
length: null       # the rod length (m; train: in the target's units) when known. null: train takes a generated
                   # target's own and estimates it for files and images; simulate uses 1
theta0: 0.0        # clamp angle (rad from +x); train takes it from the target
origin: [0.0, 0.0]
gravity: [0.0, -1.0, 0.0]  # the direction of gravity (normalised); a z component puts the rod in space
clamp_frame: null  # the clamp's material frame, rows d1, d2, d3 ([[..], [..], [..]]); null: the plane's from theta0
b2: null           # B2/B1: bending stiffness about d2 (out of the plane) over the in-plane one; null: 1 (round), or
                   # the section's with rod.si
poisson: null      # Poisson's ratio in (-1, 0.5]: twist_ratio = 1/(1 + poisson) when twist_ratio is null; null: 0.5
twist_ratio: null  # C/B1: the twisting stiffness over the in-plane bending stiffness
si: null           # {youngs_modulus, density, radius | (area, second_moment), g}: eta from SI units
eta_uncertainty: 0.05  # relative half-width u of the interval eta (1 +- u) that train's sensitivity (metrics.json)
                       # and tolerance report cover; null: 0 (the nominal eta alone)
