#!/usr/bin/env python3
"""Known answers for the recurrent policy from the authors' JAX implementation.

Builds the authors' recurrent policy (their `GRUEncoder`, `NeuralGaussDecoder`, tanh
bijector and `create_recurrent_neural_gauss_policy`) at small sizes, perturbs every
parameter (so biases, LayerNorm scales and the log-std all matter), and records, for a
fixed batch of observation/action paths:

* the per-path `pathwise_log_prob` (P3O.md §8.4; the actions include values past the
  0.99995 clip of §8.1),
* the deterministic action tanh(mu) of every step along every path (their `sample`),
* the loss -mean(pathwise_log_prob) and its gradient for every parameter (what their
  `train_recurrent_neural_gauss_policy_pathwise` feeds to Adam).

The Rust test `the_recurrent_policy_matches_the_reference_implementation`
(p3o/src/nets/tests.rs) loads the JSON this writes and checks the port against it. This
script only calls the authors' library; it needs their package
(github.com/Sahel13/particle-pomdp, MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu python3 recurrent_fixture.py OUT.json
"""
import sys

import jax

jax.config.update("jax_enable_x64", True)  # as every P3O driver of the reference does

import numpy as np
from jax import numpy as jnp, random
from distrax import Block
from flax.linen.initializers import constant

from ppomdp.bijector import Tanh
from ppomdp.policy.arch import GRUEncoder, NeuralGaussDecoder
from ppomdp.policy.gauss import create_recurrent_neural_gauss_policy

from common import perturb, write

D_Z, D_A, B, SLOTS = 2, 2, 5, 7  # light-dark's dimensions; 5 paths of T + 1 = 7 slots
DENSE, RECURRENT, DECODER, INIT_STD = (16, 12), (8, 6), (16, 10), 0.7


def main(path):
    encoder = GRUEncoder(feature_fn=lambda x: x, dense_sizes=DENSE,
                         recurr_sizes=RECURRENT, use_layer_norm=True)
    decoder = NeuralGaussDecoder(decoder_sizes=DECODER, output_dim=D_A,
                                 init_log_std=constant(np.log(INIT_STD)))
    policy = create_recurrent_neural_gauss_policy(encoder, decoder, Block(Tanh(), ndims=1))
    key = random.key(7)
    key, init_key, perturb_key, z_key, a_key = random.split(key, 5)
    params = policy.init(rng_key=init_key, obs_dim=D_Z, action_dim=D_A, batch_dim=B)

    params = perturb(params, perturb_key, 0.3)

    observations = 1.5 * random.normal(z_key, (SLOTS, B, D_Z))
    actions = jnp.tanh(1.2 * random.normal(a_key, (SLOTS, B, D_A)))
    # Actions beyond the clip: the log-prob is evaluated at the clipped pre-image.
    actions = actions.at[3, 1, 0].set(0.999999).at[5, 2, 1].set(-0.99997).at[2, 4, 0].set(1.0)

    log_probs = policy.pathwise_log_prob(actions, observations, params)

    carry = policy.reset(B)
    means = []
    for k in range(SLOTS - 1):
        carry, _, mean = policy.sample(random.key(0), carry, actions[k], observations[k], params)
        means.append(mean)
    means = jnp.stack(means)  # (T, B, D_A): tanh(mu) of the action at slot k + 1

    def loss_fn(p):
        return -jnp.mean(policy.pathwise_log_prob(actions, observations, p))

    loss, grads = jax.value_and_grad(loss_fn)(params)

    out = {
        "source": "github.com/Sahel13/particle-pomdp (MIT): GRUEncoder, NeuralGaussDecoder, "
                  "Tanh bijector, create_recurrent_neural_gauss_policy; jax " + jax.__version__,
        "sizes": {"d_obs": D_Z, "d_action": D_A, "paths": B, "slots": SLOTS,
                  "dense": DENSE, "recurrent": RECURRENT, "decoder": DECODER},
        "observations": np.asarray(observations).ravel().tolist(),
        "actions": np.asarray(actions).ravel().tolist(),
        "log_probs": np.asarray(log_probs).tolist(),
        "means": np.asarray(means).ravel().tolist(),
    }
    write(path, out, params, loss, grads)

if __name__ == "__main__":
    main(sys.argv[1])
