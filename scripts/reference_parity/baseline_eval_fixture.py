#!/usr/bin/env python3
"""Known answers in distribution for the baselines' evaluation from the authors' JAX code.

Each baseline reports the mean return of deterministic rollouts in the true simulator
(EVALUATION.md §2; BASELINES.md §3.8): T + 1 actions `tanh(m(·))` from t = 0 to T, each
rewarded with r(s_t, a_t, t), the last with the terminal cost, while the known-model
belief filter follows the observations. The rollouts are random, so this script records
the law of their returns (`common.summary` of `RUNS` of them) from each method's
`policy_evaluation` on light-dark-2d, run unchanged on the small perturbed policies of
`slac_fixture.py` (the GRU history policy on observations), `dvrl_fixture.py` (particles
and weights) and `dsmc_fixture.py` (the raw particles and their mean, §8.3 Q3), with the
number of belief particles those policies were built for.

The Rust test `baseline_evaluations_match_the_reference_in_distribution`
(baselines/tests/networks.rs) loads the same policies from those scripts' fixtures, runs
each method's own evaluation as many times, and compares the returns by Welch's t. This
script only calls the authors' library; it needs their package
(github.com/Sahel13/particle-pomdp, MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu \\
        python3 baseline_eval_fixture.py ../../baselines/tests/data/baseline_eval_reference.json
"""
import json
import sys

import jax
import numpy as np
from jax import numpy as jnp, random

import dsmc_fixture
import dvrl_fixture
import slac_fixture
from baselines.dsmc import utils as dsmc_utils
from baselines.dvrl import utils as dvrl_utils
from baselines.slac import utils as slac_utils
from common import joint_state, summary

RUNS = 4096
METHODS = (("slac", slac_fixture, slac_utils), ("dvrl", dvrl_fixture, dvrl_utils),
           ("dsmc", dsmc_fixture, dsmc_utils))


def main(path):
    env = dvrl_fixture.env
    out = {"source": "github.com/Sahel13/particle-pomdp (MIT): baselines.{slac,dvrl,dsmc}."
                     "utils.policy_evaluation on the policies of the {slac,dvrl,dsmc} "
                     "fixtures; jax " + jax.__version__,
           "runs": RUNS, "horizon": env.num_time_steps, "methods": {}}
    for c, (name, fixture, utils) in enumerate(METHODS):
        policy, critic, params = fixture.networks(fixture.fixture_keys())
        _, train_state = joint_state(utils.policy_sample_and_log_prob, policy, critic, params)
        extra = {"policy_network": policy} if name == "slac" else {}
        rewards, *_ = utils.policy_evaluation(
            rng_key=random.fold_in(random.key(21), c), num_time_steps=env.num_time_steps,
            num_trajectory_samples=RUNS, num_belief_particles=fixture.M,
            init_dist=env.init_dist, belief_prior=env.belief_prior,
            policy_state=train_state.policy_state, trans_model=env.trans_model,
            obs_model=env.obs_model, reward_fn=env.reward_fn, **extra)
        assert rewards.shape == (env.num_time_steps + 1, RUNS), rewards.shape
        returns = np.asarray(jnp.sum(rewards, axis=0), np.float64)
        out["methods"][name] = {"fixture": f"{name}_reference.json", "particles": fixture.M,
                                "returns": summary(returns)}
        print(f"{name}: {RUNS} returns, mean {returns.mean():.4f}, SD {returns.std():.4f}")
    with open(path, "w") as f:
        json.dump(out, f)
    print(f"wrote {path}")


if __name__ == "__main__":
    main(sys.argv[1])
