#!/usr/bin/env python3
"""Known answers for the attention (belief-set) policy from the authors' JAX implementation.

Builds the authors' attention policy (their `AttentionEncoder` with an identity feature
map, `NeuralGaussDecoder`, tanh bijector and `create_attention_policy`) at small sizes,
perturbs every parameter, and records, for fixed weighted particle sets and actions:

* the encoder's embedding of every belief (P3O.md §8.5: one multi-head self-attention
  layer, two GELU Dense layers, weighted mean pooling, a final Dense),
* the per-pair `log_prob` and the deterministic action tanh(mu),
* the loss -mean(log_prob) and its gradient for every parameter (what their
  `train_attention_policy` feeds to Adam).

The Rust test `the_attention_policy_matches_the_reference_implementation` (p3o) checks the
port against the JSON this writes. Needs the authors' package importable, as for
`recurrent_fixture.py`:

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu python3 attention_fixture.py OUT.json
"""
import sys

import jax

jax.config.update("jax_enable_x64", True)  # as every P3O driver of the reference does

import numpy as np
from jax import numpy as jnp, random
from distrax import Block
from flax.linen.initializers import constant

from ppomdp.bijector import Tanh
from ppomdp.policy.arch import AttentionEncoder, NeuralGaussDecoder
from ppomdp.policy.attention import create_attention_policy

from common import perturb, write

D_PHI, D_A, B, M = 3, 2, 4, 5  # 4 beliefs of 5 particles with 3 features, 2 actions
HIDDEN, ATTENTION, OUTPUT, HEADS, DECODER, INIT_STD = 12, 8, 10, 2, (16, 10), 0.7


def main(path):
    encoder = AttentionEncoder(feature_fn=lambda x: x, hidden_size=HIDDEN,
                               attention_size=ATTENTION, output_dim=OUTPUT, num_heads=HEADS)
    decoder = NeuralGaussDecoder(decoder_sizes=DECODER, output_dim=D_A,
                                 init_log_std=constant(np.log(INIT_STD)))
    policy = create_attention_policy(encoder, decoder, Block(Tanh(), ndims=1))
    key = random.key(11)
    key, init_key, perturb_key, x_key, w_key, a_key = random.split(key, 6)
    params = policy.init(rng_key=init_key, particle_dim=D_PHI, action_dim=D_A,
                         batch_size=B, num_particles=M)

    params = perturb(params, perturb_key, 0.1)

    particles = random.normal(x_key, (B, M, D_PHI))
    weights = jnp.exp(random.normal(w_key, (B, M)))  # positive, not normalised
    actions = jnp.tanh(1.2 * random.normal(a_key, (B, D_A)))
    actions = actions.at[1, 0].set(0.999999).at[3, 1].set(-1.0)  # past the clip

    embedding = encoder.apply({"params": params["encoder"]}, particles, weights)
    log_probs = policy.log_prob(actions, particles, weights, params)
    _, means = policy.sample(random.key(0), particles, weights, params)

    def loss_fn(p):
        return -jnp.mean(policy.log_prob(actions, particles, weights, p))

    loss, grads = jax.value_and_grad(loss_fn)(params)

    out = {
        "source": "github.com/Sahel13/particle-pomdp (MIT): AttentionEncoder, NeuralGaussDecoder, "
                  "Tanh bijector, create_attention_policy; jax " + jax.__version__,
        "sizes": {"d_feature": D_PHI, "d_action": D_A, "beliefs": B, "particles": M,
                  "hidden": HIDDEN, "attention": ATTENTION, "output": OUTPUT, "heads": HEADS,
                  "decoder": DECODER},
        "particles": np.asarray(particles).ravel().tolist(),
        "weights": np.asarray(weights).ravel().tolist(),
        "actions": np.asarray(actions).ravel().tolist(),
        "embedding": np.asarray(embedding).ravel().tolist(),
        "log_probs": np.asarray(log_probs).tolist(),
        "means": np.asarray(means).ravel().tolist(),
    }
    write(path, out, params, loss, grads)

if __name__ == "__main__":
    main(sys.argv[1])
