#!/usr/bin/env python3
"""Known answers for DVRL's networks and SAC losses from the authors' JAX implementation.

Builds the authors' DVRL `PolicyNetwork` and twin `CriticNetwork` (light-dark-2d's
feature map, a small belief of M particles, small widths), perturbs every parameter, gives
the target critic parameters of its own, and on one batch of B transitions records:

* the actor's `(mean, log_std)` on the current beliefs and the critics' values on the
  stored actions;
* their `critic_train_step` (α = 0.2, γ = 0.99): its loss and gradient for every critic
  parameter, with the standard normals its target action was drawn with;
* their `policy_train_step`: its loss and gradient for every actor parameter, with its
  standard normals. This is the reference's form, with the actor reading the next belief
  and the critic the current one (BASELINES.md §8.3, Q1);
* `steps`: three whole `gradient_step`s on that batch with their optimisers
  (`optax.adam` at the policy's and the critic's learning rates; τ = 0.005): the normals
  of each and every parameter of the policy, the critic and the target critic after them.

Their step functions run unchanged; the gradients are read back through an optimiser
that keeps the gradient it is handed as its state and leaves the parameters alone. The
drivers of the baselines run in float32, as this does.

The Rust tests `dvrl_matches_the_reference_implementation` and
`dvrl_gradient_steps_match_the_reference_implementation` (baselines/tests/networks.rs)
check the port against the JSON this writes. This script only calls the authors' library;
it needs their package (github.com/Sahel13/particle-pomdp, MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu \\
        python3 dvrl_fixture.py ../../baselines/tests/data/dvrl_reference.json
"""
import sys

import jax
import numpy as np
import optax
from flax.training.train_state import TrainState
from jax import numpy as jnp, random

from baselines.common import JointTrainState
from baselines.dvrl.arch import CriticNetwork, PolicyNetwork
from baselines.dvrl.dvrl import critic_train_step, gradient_step, policy_train_step
from baselines.dvrl.utils import policy_sample_and_log_prob
from ppomdp.core import BeliefState
from ppomdp.envs.pomdps import LightDark2DEnv

from common import (arrays, belief_batch_fields, joint_state, perturb, perturbed_critics,
                    transition_batch, write_sac_step)

B, M, ENCODING, HIDDEN, ALPHA, GAMMA = 5, 4, 6, (8, 8), 0.2, 0.99
POLICY_LR, CRITIC_LR, TAU, STEPS = 3e-4, 1e-3, 0.005, 3


def belief(key):
    x_key, w_key = random.split(key)
    particles = 2.0 * random.normal(x_key, (B, M, env.state_dim))
    log_weights = random.normal(w_key, (B, M))
    weights = jax.nn.softmax(log_weights, axis=-1)
    return BeliefState(particles=particles, log_weights=log_weights, weights=weights,
                       resampling_indices=jnp.zeros((B, M), jnp.int32))


env = LightDark2DEnv


def fixture_keys():
    """The keys of this fixture: `networks` takes the first five."""
    return random.split(random.key(5), 10)


def networks(keys):
    """Their policy and twin critic at the small sizes above, each parameter perturbed, and
    a target critic of its own, from `keys[0..5]`: `(policy, critic, (policy_params,
    critic_params, target_params))`. `baseline_eval_fixture.py` evaluates the policy."""
    policy = PolicyNetwork(feature_fn=env.feature_fn, encoding_dim=ENCODING,
                           hidden_sizes=HIDDEN, output_dim=env.action_dim)
    critic = CriticNetwork(feature_fn=env.feature_fn, time_norm=env.num_time_steps,
                           encoding_dim=ENCODING, hidden_sizes=HIDDEN, num_critics=2)
    dummy = (jnp.empty((1, M, env.state_dim)), jnp.empty((1, M)))
    policy_params = perturb(policy.init(keys[0], *dummy)["params"], keys[1], 0.3)
    critic_params = critic.init(keys[2], *dummy, jnp.empty((1, env.action_dim)),
                                jnp.empty((1,), jnp.int32))
    critic_params, target_params = perturbed_critics(critic_params, keys[3:5])
    return policy, critic, (policy_params, critic_params, target_params)


def main(path):
    keys = fixture_keys()
    policy, critic, params = networks(keys)
    policy_params, critic_params, target_params = params

    current, following = belief(keys[5]), belief(keys[6])
    state = transition_batch(keys[7:9], current, following, env.action_dim)
    actions, time_idxs = state.actions, state.time_idxs

    apply_policy, train_state = joint_state(policy_sample_and_log_prob, policy, critic, params)

    critic_key, policy_key = keys[9], random.fold_in(keys[9], 1)
    critic_step = critic_train_step(critic_key, train_state, state, ALPHA, GAMMA)
    policy_step = policy_train_step(policy_key, train_state, state, ALPHA)

    def noise(key, particles, weights, params=policy_params):
        """The standard normals behind their sample: checked against their own action."""
        eps = random.normal(key, (B, env.action_dim))
        mean, log_std = policy.apply({"params": params}, particles, weights)
        action, _, _ = apply_policy(rng_key=key, particles=particles, weights=weights,
                                    params=params)
        assert np.allclose(jnp.tanh(mean + jnp.exp(log_std) * eps), action, atol=1e-6)
        return eps

    critic_eps = noise(critic_key, following.particles, following.weights)
    policy_eps = noise(policy_key, following.particles, following.weights)
    mean, log_std = policy.apply({"params": policy_params}, current.particles, current.weights)
    q = critic.apply(critic_params, current.particles, current.weights, actions, time_idxs)

    flat = lambda x: np.asarray(x, np.float64).ravel().tolist()
    out = {
        "source": "github.com/Sahel13/particle-pomdp (MIT): baselines.dvrl PolicyNetwork, "
                  "CriticNetwork, critic_train_step, policy_train_step; jax " + jax.__version__,
        "sizes": {"batch": B, "particles": M, "d_state": env.state_dim,
                  "d_action": env.action_dim, "encoding": ENCODING, "hidden": HIDDEN[0],
                  "horizon": env.num_time_steps},
        "alpha": ALPHA, "gamma": GAMMA,
        **belief_batch_fields(current, following, state, mean, log_std, q),
    }
    # Whole gradient steps as their training loop runs them (`gradient_step`: the critic's
    # Adam step, the actor's Adam step on the updated critic, the Polyak blend), with
    # their optimisers (optax.adam at the two learning rates), on the same batch.
    train = JointTrainState(
        TrainState.create(apply_fn=apply_policy, params=policy_params,
                          tx=optax.adam(POLICY_LR)),
        TrainState.create(apply_fn=critic.apply, params=critic_params,
                          tx=optax.adam(CRITIC_LR)),
        target_params)
    step_eps = {"critic_eps": [], "policy_eps": []}
    for k in range(STEPS):
        step_key = random.fold_in(keys[9], 100 + k)
        step_critic_key, step_policy_key = random.split(step_key)  # as gradient_step splits
        params_now = train.policy_state.params
        step_eps["critic_eps"] += flat(noise(step_critic_key, following.particles,
                                             following.weights, params_now))
        train, _, _ = gradient_step(step_key, train, state, ALPHA, GAMMA, TAU)
        # Their actor step samples with the policy before its update: the same parameters.
        step_eps["policy_eps"] += flat(noise(step_policy_key, following.particles,
                                             following.weights, params_now))
    out["steps"] = dict(
        step_eps, count=STEPS, policy_lr=POLICY_LR, critic_lr=CRITIC_LR, tau=TAU,
        policy_params=arrays(train.policy_state.params),
        critic_params=arrays(train.critic_state.params["params"]),
        target_params=arrays(train.critic_target_params["params"]))
    write_sac_step(path, out, (policy_params, critic_params, target_params), critic_step,
                   policy_step, critic_eps, policy_eps)


if __name__ == "__main__":
    main(sys.argv[1])
