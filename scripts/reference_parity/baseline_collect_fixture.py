#!/usr/bin/env python3
"""Known answers in distribution for the baselines' episode collection from the authors'
JAX code.

Every baseline trains on what its behaviour policy collects (BASELINES.md §3.2): T + 1
records per episode, `(t, z_t, b_t, a_t, r_t = R(s_t, a_t, t), d_t = 1[t = T])`, the
belief from the known-model filter and the action sampled from the behaviour policy
(SLAC's GRU on the observations, DVRL's policy on particles and weights, DualSMC's planner
over its policy and critic). The episodes are random, so this script records the law of
what they contain: `RUNS` episodes of each method's `pomdp_rollout` on light-dark-2d, run
unchanged on the policies (and DualSMC's critics) of `slac_fixture.py`, `dvrl_fixture.py`
and `dsmc_fixture.py`, with as many belief particles as those policies read; DualSMC's
planner as the reference runs it (W⁰ = 1, P = M, K = 2). For each episode it computes

* `return`: the sum of the stored rewards; `terminal_reward`: the reward at t = T;
* `action_0`, `action_1`: each action component averaged over the episode;
* `belief_x`, `belief_y`: the stored belief's weighted mean position, averaged likewise;
* `weight_concentration`: the stored weights' Σ w², averaged likewise;
* `observation_0`: the first observation component, averaged likewise;

and writes each statistic's moments over the episodes (`common.summary`). It checks the stored
times (0..T) and done flags (1 at t = T only) exactly.

The Rust test `baseline_collection_matches_the_reference_in_distribution`
(baselines/tests/networks.rs) collects as many episodes with each method's behaviour
actor on the same weights and compares every statistic by Welch's t. This script only
calls the authors' library; it needs their package (github.com/Sahel13/particle-pomdp,
MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu \\
        python3 baseline_collect_fixture.py \\
        ../../baselines/tests/data/baseline_collect_reference.json
"""
import json
import sys

import jax
import numpy as np
from jax import numpy as jnp, random

import dsmc_fixture
import dvrl_fixture
import slac_fixture
from baselines.dsmc import dsmc as dsmc_method, utils as dsmc_utils
from baselines.dvrl import dvrl as dvrl_method, utils as dvrl_utils
from baselines.slac import slac as slac_method, utils as slac_utils
from common import joint_state, summary

RUNS, PLANNER_STEPS = 4096, 2


def by_episode(x, time_major):
    """A rollout field as (episode, slot, ...): the DVRL and DualSMC rollouts flatten
    (slot, episode), SLAC's returns (episode, slot)."""
    steps = env.num_time_steps + 1
    if time_major:
        x = jnp.reshape(x, (steps, RUNS) + x.shape[1:])
        return np.asarray(jnp.swapaxes(x, 0, 1), np.float64)
    return np.asarray(x, np.float64)


def statistics(rollout, time_major):
    field = lambda x: by_episode(x, time_major)
    times, done = field(rollout.time_idxs), field(rollout.done_flags)
    steps = env.num_time_steps + 1
    assert times.shape == (RUNS, steps), times.shape
    assert (times == np.arange(steps)).all(), "stored times"
    assert (done == (np.arange(steps) == env.num_time_steps)).all(), "stored done flags"
    rewards, actions = field(rollout.rewards), field(rollout.actions)
    x, w = field(rollout.belief_states.particles), field(rollout.belief_states.weights)
    z = field(rollout.observations)
    belief_mean = np.einsum("nkm,nkmd->nkd", w, x)
    per_episode = {
        "return": rewards.sum(1), "terminal_reward": rewards[:, -1],
        "action_0": actions[..., 0].mean(1), "action_1": actions[..., 1].mean(1),
        "belief_x": belief_mean[..., 0].mean(1), "belief_y": belief_mean[..., 1].mean(1),
        "weight_concentration": (w ** 2).sum(-1).mean(1),
        "observation_0": z[..., 0].mean(1),
    }
    return {k: summary(v) for k, v in per_episode.items()}


env = dvrl_fixture.env._replace(num_envs=RUNS)


def main(path):
    out = {"source": "github.com/Sahel13/particle-pomdp (MIT): baselines.{slac,dvrl,dsmc} "
                     "pomdp_rollout on the policies of the {slac,dvrl,dsmc} fixtures; jax "
                     + jax.__version__,
           "runs": RUNS, "horizon": env.num_time_steps, "planner_steps": PLANNER_STEPS,
           "methods": {}}
    for c, (name, fixture, method, utils) in enumerate((
            ("slac", slac_fixture, slac_method, slac_utils),
            ("dvrl", dvrl_fixture, dvrl_method, dvrl_utils),
            ("dsmc", dsmc_fixture, dsmc_method, dsmc_utils))):
        policy, critic, params = fixture.networks(fixture.fixture_keys())
        _, train_state = joint_state(utils.policy_sample_and_log_prob, policy, critic, params)
        key = random.fold_in(random.key(31), c)
        m = fixture.M
        if name == "slac":
            rollout = method.pomdp_rollout(key, env, train_state.policy_state, policy, m, False)
        elif name == "dvrl":
            rollout = method.pomdp_rollout(key, env, train_state.policy_state, m, False)
        else:
            rollout = method.pomdp_rollout(key, env, train_state, m, m, PLANNER_STEPS,
                                           fixture.ALPHA, fixture.GAMMA, False)
        stats = statistics(rollout, time_major=name != "slac")
        out["methods"][name] = {"fixture": f"{name}_reference.json", "particles": m,
                                "statistics": stats}
        print(name, {k: round(v["mean"], 4) for k, v in stats.items()})
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print(f"wrote {path}")


if __name__ == "__main__":
    main(sys.argv[1])
