# kappa0(s) = output_scale * MLP(features(2s/S - 1)): `depth` hidden layers of `width` units. The default, 1 x 32
# SiLU, is MLPCurvature()'s: 97 parameters, under the 101 points of the paper's targets, so Levenberg-Marquardt
# (which needs at least as many points as parameters) takes it; first-order optimisers (adam, adam_lbfgs, lbfgs)
# take any size, e.g. surrogate.width=64 surrogate.depth=2. SiLU trains from scratch better than tanh
# (docs/results/training.md).
_target_: rodnet.surrogates.MLPCurvature
batch: 1
width: 32
depth: 1
activation: silu         # tanh | sin (SIREN initialisation) | silu | gelu | softplus
first_layer_scale: 3.0   # first layer's weights x this (sin: SIREN's omega_0)
output_scale: 1.0        # kappa0 S = output_scale x the network's output
fourier: 0               # F > 0: Fourier features sin/cos(pi 2^k u), k < F, for sharp turns
