# kappa0(s) as a Legendre series on 2s/S - 1 (the paper's degree, not its monomial basis: docs/physics.md §7).
# The length is the target's, passed by scripts/train.py.
_target_: rodnet.surrogates.PolynomialCurvature
batch: 1
degree: 14
