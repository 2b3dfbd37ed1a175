#!/usr/bin/env python3
"""Known answers for DualSMC's networks and SAC losses from the authors' JAX implementation.

Builds the authors' DualSMC `PolicyNetwork` (a DenseGeneral over the particles and their
unweighted mean, the dual-head decoder, the squashed log-std) and its single state
`CriticNetwork` (light-dark-2d's feature map, small widths), perturbs every parameter,
gives the target critic parameters of its own, and on one batch of B transitions with
M-particle beliefs records:

* the actor's `(mean, log_std)` on the current beliefs and the critic's values on the
  stored actions;
* their `critic_train_step` (α = 0.2, γ = 0.99) and `policy_train_step`: each loss, its
  gradient for every parameter, and the standard normals behind its sample (checked
  against their own action). Their policy reads the raw particles (BASELINES.md §8.3, Q3).

The beliefs are one-hot (a random particle carries all the weight), so their
hidden-state draws are that particle whatever the key. Their step functions run
unchanged; the gradients are read back through an optimiser that keeps them (float32,
as their drivers run).

The Rust test `dsmc_matches_the_reference_implementation` (baselines/tests/networks.rs)
checks the port against the JSON this writes. This script only calls the authors' library;
it needs their package (github.com/Sahel13/particle-pomdp, MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu \\
        python3 dsmc_fixture.py ../../baselines/tests/data/dsmc_reference.json
"""
import sys

import jax
import numpy as np
from jax import numpy as jnp, random

from baselines.dsmc.arch import CriticNetwork, PolicyNetwork
from baselines.dsmc.dsmc import critic_train_step, policy_train_step
from baselines.dsmc.utils import policy_sample_and_log_prob
from ppomdp.core import BeliefState
from ppomdp.envs.pomdps import LightDark2DEnv

from common import (belief_batch_fields, joint_state, perturb, perturbed_critics,
                    transition_batch, write_sac_step)

env = LightDark2DEnv
B, M, ENCODING, HIDDEN, ALPHA, GAMMA = 5, 4, 6, (8, 8), 0.2, 0.99


def one_hot_belief(key):
    x_key, h_key = random.split(key)
    particles = 2.0 * random.normal(x_key, (B, M, env.state_dim))
    weights = jax.nn.one_hot(random.randint(h_key, (B,), 0, M), M)
    return BeliefState(particles=particles, log_weights=jnp.log(weights), weights=weights,
                       resampling_indices=jnp.zeros((B, M), jnp.int32))


def networks(keys):
    """Their policy and critic at the small sizes above, each parameter perturbed, and a
    target critic of its own, from `keys[0..5]`: `(policy, critic, (policy_params,
    critic_params, target_params))`. The planner fixture (`dsmc_planner_fixture.py`)
    builds the same networks."""
    policy = PolicyNetwork(feature_fn=env.feature_fn, time_norm=env.num_time_steps,
                           encoding_dim=ENCODING, hidden_sizes=HIDDEN,
                           output_dim=env.action_dim)
    critic = CriticNetwork(feature_fn=env.feature_fn, time_norm=env.num_time_steps,
                           hidden_sizes=HIDDEN)
    policy_params = policy.init(keys[0], jnp.empty((1, M, env.state_dim)))["params"]
    policy_params = perturb(policy_params, keys[1], 0.3)
    critic_params = critic.init(keys[2], jnp.empty((1, env.state_dim)),
                                jnp.empty((1, env.action_dim)), jnp.empty((1,), jnp.int32))
    critic_params, target_params = perturbed_critics(critic_params, keys[3:5])
    return policy, critic, (policy_params, critic_params, target_params)


def fixture_keys():
    """The keys of this fixture: `networks` takes the first five."""
    return random.split(random.key(13), 10)


def main(path):
    keys = fixture_keys()
    policy, critic, networks_params = networks(keys)
    policy_params, critic_params, target_params = networks_params

    current, following = one_hot_belief(keys[5]), one_hot_belief(keys[6])
    state = transition_batch(keys[7:9], current, following, env.action_dim)
    actions, time_idxs = state.actions, state.time_idxs

    apply_policy, train_state = joint_state(policy_sample_and_log_prob, policy, critic,
                                            networks_params)
    critic_key, policy_key = random.split(keys[9])
    critic_step = critic_train_step(critic_key, train_state, state, ALPHA, GAMMA)
    policy_step = policy_train_step(policy_key, train_state, state, ALPHA)

    def noise(key, particles):
        """Both steps draw their sample with the first half of a split of their key."""
        _, sub_key = random.split(key)
        eps = random.normal(sub_key, (B, env.action_dim))
        mean, log_std = policy.apply({"params": policy_params}, particles)
        action, _, _ = apply_policy(rng_key=sub_key, particles=particles,
                                    params=policy_params)
        assert np.allclose(jnp.tanh(mean + jnp.exp(log_std) * eps), action, atol=1e-6)
        return eps

    critic_eps = noise(critic_key, following.particles)
    policy_eps = noise(policy_key, current.particles)
    mean, log_std = policy.apply({"params": policy_params}, current.particles)
    hot = jnp.argmax(current.weights, axis=-1)
    q = critic.apply(critic_params, current.particles[jnp.arange(B), hot], actions,
                     time_idxs)

    out = {
        "source": "github.com/Sahel13/particle-pomdp (MIT): baselines.dsmc PolicyNetwork, "
                  "CriticNetwork, critic_train_step, policy_train_step; jax " + jax.__version__,
        "sizes": {"batch": B, "particles": M, "d_state": env.state_dim,
                  "d_action": env.action_dim, "encoding": ENCODING, "hidden": HIDDEN[0],
                  "horizon": env.num_time_steps},
        "alpha": ALPHA, "gamma": GAMMA,
        **belief_batch_fields(current, following, state, mean, log_std, q),
    }
    write_sac_step(path, out, (policy_params, critic_params, target_params), critic_step,
                   policy_step, critic_eps, policy_eps)


if __name__ == "__main__":
    main(sys.argv[1])
