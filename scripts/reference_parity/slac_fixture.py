#!/usr/bin/env python3
"""Known answers for SLAC's networks and SAC losses from the authors' JAX implementation.

Builds the authors' SLAC `PolicyNetwork` (their `GRUEncoder` and dual-head decoder, small
widths) and twin state `CriticNetwork`, perturbs every parameter, gives the target critic
parameters of its own, and on a batch of B whole light-dark-2d episodes (T + 1 = 31 steps,
time-major as their `gradient_step` hands them on) records:

* their `critic_train_step` (α = 0.2, γ = 0.99): its loss, a sum over time of per-step
  means, and its gradient for every critic parameter;
* their `policy_train_step`: its loss and its gradient for every actor parameter;
* the standard normals behind every action the two losses sample, recovered by replaying
  their key splits and checked against their own policy's actions step by step.

The stored beliefs are one-hot (a random particle per step carries all the weight), so
their hidden-state draws `sample_hidden_states` are that particle, whatever the key: the
port's draws agree without sharing a random stream. The observations and beliefs of
consecutive steps are consistent (`z'_t = z_{t+1}`), as in recorded episodes.

Their step functions run unchanged; the gradients are read back through an optimiser
that keeps the gradient it is handed as its state. The drivers of the baselines run in
float32, as this does.

The Rust test `slac_matches_the_reference_implementation` (baselines/tests/networks.rs)
checks the port against the JSON this writes. This script only calls the authors' library;
it needs their package (github.com/Sahel13/particle-pomdp, MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu \\
        python3 slac_fixture.py ../../baselines/tests/data/slac_reference.json
"""
import sys

import jax
import numpy as np
from jax import numpy as jnp, random

from baselines.slac.arch import CriticNetwork, PolicyNetwork
from baselines.slac.slac import critic_train_step, policy_train_step
from baselines.slac.utils import policy_sample_and_log_prob
from ppomdp.core import BeliefState
from ppomdp.envs.core import POMDPState
from ppomdp.envs.pomdps import LightDark2DEnv
from ppomdp.policy.arch import DualHeadMLPDecoder, GRUEncoder

from common import joint_state, perturb, perturbed_critics, write_sac_step

env = LightDark2DEnv
B, M, ALPHA, GAMMA = 2, 3, 0.2, 0.99
DENSE, RECURRENT, HIDDEN = (16, 12), (8, 6), (8, 8)
S = env.num_time_steps + 1  # steps per stored episode, t = 0..T


def fixture_keys():
    """The keys of this fixture: `networks` takes the first five."""
    return random.split(random.key(9), 12)


def networks(keys):
    """Their GRU history policy and twin state critic at the small sizes above, each
    parameter perturbed, and a target critic of its own, from `keys[0..5]`: `(policy,
    critic, (policy_params, critic_params, target_params))`. `baseline_eval_fixture.py`
    evaluates the policy."""
    policy = PolicyNetwork(
        encoder=GRUEncoder(feature_fn=lambda x: x, dense_sizes=DENSE, recurr_sizes=RECURRENT,
                           use_layer_norm=True),
        decoder=DualHeadMLPDecoder(decoder_sizes=HIDDEN, output_dim=env.action_dim))
    critic = CriticNetwork(feature_fn=env.feature_fn, time_norm=env.num_time_steps,
                           hidden_sizes=HIDDEN, num_critics=2)
    policy_params = policy.init(keys[0], policy.reset(B), jnp.empty((B, env.obs_dim)))["params"]
    policy_params = perturb(policy_params, keys[1], 0.3)
    critic_params = critic.init(keys[2], jnp.empty((1, env.state_dim)),
                                jnp.empty((1, env.action_dim)), jnp.empty((1,), jnp.int32))
    critic_params, target_params = perturbed_critics(critic_params, keys[3:5])
    return policy, critic, (policy_params, critic_params, target_params)


def batch(keys):
    """The fixture's batch of B episodes from `keys[5:10]`, time-major: `(z, x, w,
    state)`, the observations and the particles and one-hot weights of slots 0..S, and
    the stored transitions of slots 0..S−1 as their `POMDPState`.
    `baseline_run_fixture.py` reads the networks on it."""
    # Slot k = 0..S of every episode: z_k, X_k with one-hot weights on particle hot[k].
    z = 2.0 * random.normal(keys[5], (S + 1, B, env.obs_dim))
    x = 2.0 * random.normal(keys[6], (S + 1, B, M, env.state_dim))
    hot = random.randint(keys[7], (S + 1, B), 0, M)
    w = jax.nn.one_hot(hot, M)
    beliefs = lambda k: BeliefState(particles=x[k], log_weights=jnp.log(w[k]), weights=w[k],
                                    resampling_indices=jnp.zeros((S, B, M), jnp.int32))
    actions = random.uniform(keys[8], (S, B, env.action_dim), minval=-0.9, maxval=0.9)
    rewards = random.normal(keys[9], (S, B))
    time_idxs = jnp.broadcast_to(jnp.arange(S, dtype=jnp.int32)[:, None], (S, B))
    done = (time_idxs == env.num_time_steps).astype(jnp.float32)
    state = POMDPState(states=None, carry=None, observations=z[:S],
                       belief_states=beliefs(slice(0, S)), actions=actions, next_states=None,
                       next_carry=None, next_observations=z[1:],
                       next_belief_states=beliefs(slice(1, S + 1)), rewards=rewards,
                       total_rewards=None, time_idxs=time_idxs, done_flags=done)
    return z, x, w, state


def main(path):
    keys = fixture_keys()
    policy, critic, params = networks(keys)
    policy_params, critic_params, target_params = params
    z, x, w, state = batch(keys)
    actions, rewards, done = state.actions, state.rewards, state.done_flags

    apply_policy, train_state = joint_state(policy_sample_and_log_prob, policy, critic, params)
    critic_key, policy_key = random.split(keys[10])
    critic_step = critic_train_step(critic_key, train_state, policy, state,
                                                  ALPHA, GAMMA)
    policy_step = policy_train_step(policy_key, train_state, policy, state, ALPHA)

    def replay(key, inputs, carry, splits):
        """The normals of each step's sample along their key chain, checked against it."""
        out = []
        for z_t in inputs:
            key, action_key, *_ = random.split(key, splits)
            _, mean, log_std = policy.apply({"params": policy_params}, carry, z_t)
            carry, action, _, _ = apply_policy(action_key, carry, z_t, policy_params)
            eps = random.normal(action_key, (B, env.action_dim))
            assert np.allclose(jnp.tanh(mean + jnp.exp(log_std) * eps), action, atol=1e-5)
            out.append(eps)
        return jnp.stack(out)  # (S, B, d_a)

    # Critic: z_0 primes the carry with a key of its own, then z_{t+1} gives a'_{t+1}.
    key, sub_key = random.split(critic_key)
    carry, *_ = apply_policy(sub_key, policy.reset(B), z[0], policy_params)
    critic_eps = replay(key, z[1:], carry, 4)
    # Actor: z_t gives ã_t from the zero carry.
    policy_eps = replay(policy_key, z[:S], policy.reset(B), 3)

    flat = lambda v: np.asarray(v, np.float64).ravel().tolist()
    out = {
        "source": "github.com/Sahel13/particle-pomdp (MIT): baselines.slac PolicyNetwork, "
                  "CriticNetwork, critic_train_step, policy_train_step; GRUEncoder, "
                  "DualHeadMLPDecoder; jax " + jax.__version__,
        "sizes": {"episodes": B, "steps": S, "particles": M, "d_obs": env.obs_dim,
                  "d_state": env.state_dim, "d_action": env.action_dim, "dense": DENSE,
                  "recurrent": RECURRENT, "hidden": HIDDEN[0], "horizon": env.num_time_steps},
        "alpha": ALPHA, "gamma": GAMMA,
        "layout": "time-major: slot k of episode b at row k * episodes + b",
        "observations": flat(z), "particles": flat(x), "weights": flat(w),
        "actions": flat(actions), "rewards": flat(rewards), "done": flat(done),
    }
    write_sac_step(path, out, (policy_params, critic_params, target_params), critic_step,
                   policy_step, critic_eps, policy_eps)


if __name__ == "__main__":
    main(sys.argv[1])
