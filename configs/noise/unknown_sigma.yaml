# Gaussian noise of sigma = 0.001 that the design is not told: it estimates sigma from the fit residuals,
# as it must for real data.
defaults:
  - gaussian
  - _self_
known_sigma: false
