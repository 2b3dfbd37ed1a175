#!/usr/bin/env python3
"""Known answers in distribution for DualSMC's SMC planner from the authors' JAX code.

The planner is random, so two implementations cannot agree draw for draw; with the same
networks, belief and start time, though, the action it returns has one law in both. This
script runs the authors' `planner_run` (baselines.dsmc.dsmc) many times on the networks
of `dsmc_fixture.py` (light-dark-2d, small perturbed policy and critic, a target critic
of its own; both critics' output layers scaled by 10, so that the advantages spread the
planner's weights and its selection shows) and one fixed four-particle belief near the
origin (where the policy's actions are not saturated), whose weights are uneven enough
that the adaptive resampling at depth 0 fires. It records the moments of each component
of the returned actions (`common.summary`) in four cases:

* start t = 10, their planner as it is (W⁰ = 1, unnormalised: it collapses to the first
  policy sample, BASELINES.md §6.4), against the port's `dsmc_unnormalised_planner_init`;
* start t = 10, 28 and 30 with the fix of §6.4 (W⁰ = 1/P): their `planner_init` is
  wrapped so that its weights are 1/P; everything else is their code unchanged. From
  t = 28 the depth-3 step meets the horizon (τ = T at depth 2) and runs their frozen
  `planner_step_dummy`. From t = T = 30 their done test `τ == T` never fires, so it plans
  past the horizon (§8.3 Q10, the port's `dsmc_planner_past_horizon`).

The Rust test `dsmc_planner_matches_the_reference_in_distribution`
(baselines/tests/networks.rs) repeats every case with the port's `plan` and compares
the moments of the returned actions by Welch's t. This script only calls the authors'
library; it needs their package (github.com/Sahel13/particle-pomdp, MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu \\
        python3 dsmc_planner_fixture.py ../../baselines/tests/data/dsmc_planner_reference.json
"""
import json
import sys

import jax
import numpy as np
from jax import numpy as jnp, random

import baselines.dsmc.dsmc as reference
from baselines.dsmc.utils import policy_sample_and_log_prob
from ppomdp.core import BeliefState

from common import arrays, joint_state, summary
from dsmc_fixture import ALPHA, ENCODING, GAMMA, HIDDEN, M, env, fixture_keys, networks

P, K, RUNS = 8, 3, 4000
CRITIC_SCALE = 10.0  # the critics' output layer ×10: advantages that move the weights
CASES = ((10, False), (10, True), (28, True), (30, True))  # (start time, W⁰ = 1/P)
WEIGHTS = jnp.array([0.55, 0.25, 0.15, 0.05])  # ESS 2.56 < 0.75·M: resampled at depth 0


def with_normalised_weights(planner_init):
    """Their `planner_init` with its weights W⁰ set to 1/P (§6.4's fix)."""
    def init(*args, **kwargs):
        state = planner_init(*args, **kwargs)
        return state._replace(weights=jnp.full_like(state.weights, 1.0 / P))
    return init


def scaled_output(critic_params):
    """The critic with its output layer (`MLPDecoder_0/Dense_2`) times CRITIC_SCALE."""
    head = critic_params["params"]["MLPDecoder_0"]
    out = jax.tree.map(lambda x: CRITIC_SCALE * x, head["Dense_2"])
    return {"params": {"MLPDecoder_0": dict(head, Dense_2=out)}}


def main(path):
    keys = fixture_keys()
    policy, critic, (policy_params, critic_params, target_params) = networks(keys)
    params = (policy_params, scaled_output(critic_params), scaled_output(target_params))
    _, train_state = joint_state(policy_sample_and_log_prob, policy, critic, params)
    particles = jnp.array([[0.1, 0.2, 0.02, -0.04], [0.6, 0.5, -0.06, 0.0],
                           [0.3, -0.2, 0.0, 0.08], [0.9, 0.1, 0.04, 0.02]])
    belief = BeliefState(particles=particles, log_weights=jnp.log(WEIGHTS), weights=WEIGHTS,
                         resampling_indices=jnp.zeros((M,), jnp.int32))
    original_init = reference.planner_init
    cases = []
    for c, (start, normalised) in enumerate(CASES):
        reference.planner_init = (with_normalised_weights(original_init) if normalised
                                  else original_init)
        run = jax.jit(jax.vmap(lambda key: reference.planner_run(
            key, env, train_state, belief, jnp.int32(start), K, P, M, ALPHA, GAMMA)))
        actions = np.asarray(run(random.split(random.fold_in(keys[9], c), RUNS)))
        cases.append({"start": start, "normalised_init": normalised,
                      "actions": [summary(actions[:, j]) for j in range(env.action_dim)]})
        print(f"t = {start}, normalised {normalised}: mean action {actions.mean(0)}, "
              f"SD {actions.std(0)}")
    reference.planner_init = original_init

    out = {
        "source": "github.com/Sahel13/particle-pomdp (MIT): baselines.dsmc planner_run "
                  "(planner_init's W⁰ set to 1/P where normalised_init) on the networks of "
                  "dsmc_fixture.py; jax " + jax.__version__,
        "sizes": {"particles": M, "d_state": env.state_dim, "d_action": env.action_dim,
                  "encoding": ENCODING, "hidden": HIDDEN[0], "horizon": env.num_time_steps,
                  "planner_particles": P, "planner_steps": K, "runs": RUNS},
        "alpha": ALPHA, "gamma": GAMMA,
        "belief_particles": np.asarray(particles, np.float64).ravel().tolist(),
        "belief_weights": np.asarray(WEIGHTS, np.float64).ravel().tolist(),
        "cases": cases,
        "policy_params": arrays(policy_params), "critic_params": arrays(params[1]["params"]),
        "target_params": arrays(params[2]["params"]),
    }
    with open(path, "w") as f:
        json.dump(out, f)
    print(f"wrote {path}")


if __name__ == "__main__":
    main(sys.argv[1])
