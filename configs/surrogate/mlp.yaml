# kappa0(s) = MLP(2s/S - 1). One hidden layer of 32 has 97 parameters, under the 101 points of the paper's
# targets (a design needs at least as many points as parameters); depth 2 x 32 needs 1153 points.
_target_: rodnet.surrogates.MLPCurvature
batch: 1
width: 32
depth: 1
activation: tanh   # tanh | sin | softplus | gelu | silu
first_layer_scale: 3.0
