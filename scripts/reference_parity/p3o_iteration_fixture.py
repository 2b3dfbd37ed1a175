#!/usr/bin/env python3
"""Known answers in distribution for one whole P3O iteration from the authors' JAX code.

`smc_fixture.py` pins the law of the nested SMC and of the paths extracted from it; this
script goes one step further, through the fit, as the body of their recurrent driver's
training loop runs it (`experiments/p3o_recurrent_experiment.py`): `smc`, then
`mcmc_backward_sampling` of N·MULT paths, then one pass of `batch_data` minibatches of
BATCH paths (the incomplete last one dropped), each an Adam step
(`optax.adam(LR)`, fresh moments) of `train_recurrent_neural_gauss_policy_pathwise`. It
starts every run from the perturbed small recurrent policy of `smc_fixture.py`, on
light-dark-2d with that fixture's SMC settings, and records for each of RUNS independent
iterations:

* `loss_mean`: the mean of the Adam steps' losses (each taken before its step);
* `entropy_after`: their `policy.entropy` of the fitted parameters (the log-std moves);
* `fixed_loss_after`: the fitted policy's loss on a fixed set of paths (`fixed_paths`,
  traced from one extra run of their `smc` with the initial policy, stored here).

It writes each statistic's moments (`common.summary`). The Rust test
`a_p3o_iteration_matches_the_reference_in_distribution` (p3o/src/nets/tests.rs) runs
`p3o::train::iterate` as many times from the same policy and compares them by Welch's t.
This script only calls the authors' library; it needs their package
(github.com/Sahel13/particle-pomdp, MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu \\
        python3 p3o_iteration_fixture.py ../../p3o/tests/data/p3o_iteration_reference.json
"""
import sys

import jax

jax.config.update("jax_enable_x64", True)  # as every P3O driver of the reference does

import json

import numpy as np
import optax
from jax import numpy as jnp, random
from flax.training.train_state import TrainState

from ppomdp.envs.pomdps import LightDark2DEnv
from ppomdp.policy.gauss import train_recurrent_neural_gauss_policy_pathwise
from ppomdp.smc import backward_tracing, mcmc_backward_sampling, smc
from ppomdp.smc.utils import systematic_resampling
from ppomdp.utils import batch_data

from common import summary
from smc_fixture import ETA, LAMBDA, M, MULT, N, reference_policy

LR, BATCH, RUNS, CHUNK, FIXED = 1e-3, 16, 200, 50, 16


def run_smc(policy, params, belief_resample_fn, key):
    """Their `smc` on light-dark-2d at `smc_fixture.py`'s settings, as their driver calls it."""
    env = LightDark2DEnv
    return smc(rng_key=key, num_time_steps=env.num_time_steps, num_history_particles=N,
               num_belief_particles=M, belief_prior=env.belief_prior,
               policy_prior=policy, policy_prior_params=params,
               trans_model=env.trans_model, obs_model=env.obs_model,
               reward_fn=env.reward_fn, slew_rate_penalty=LAMBDA, tempering=ETA,
               history_resample_fn=systematic_resampling,
               belief_resample_fn=belief_resample_fn)


def backward_sampled(policy, params, history_states, belief_states, key):
    """The N·MULT paths their `mcmc_backward_sampling` draws from one SMC run."""
    env = LightDark2DEnv
    sampled, _ = mcmc_backward_sampling(
        rng_key=key, num_samples=N * MULT, policy_prior=policy,
        policy_prior_params=params, trans_model=env.trans_model,
        reward_fn=env.reward_fn, slew_rate_penalty=LAMBDA, tempering=ETA,
        history_states=history_states, belief_states=belief_states)
    return sampled


def fit_pass(policy, learner, sampled, key):
    """One pass of their driver's fit: `batch_data` minibatches of BATCH paths, each a step
    of `train_recurrent_neural_gauss_policy_pathwise`: `(learner, mean of the losses)`."""
    losses = []
    for batch in batch_data(key, N * MULT, BATCH):
        learner, step_loss = train_recurrent_neural_gauss_policy_pathwise(
            learner=learner, policy=policy, actions=sampled.actions[:, batch],
            observations=sampled.observations[:, batch])
        losses.append(step_loss)
    return learner, jnp.mean(jnp.stack(losses))


def adam(params):
    """A fresh `optax.adam(LR)` train state on `params`."""
    return TrainState.create(params=params, apply_fn=lambda *_: None, tx=optax.adam(LR))


def setup():
    """The initial policy, the runs' key, the fixed paths (traced from one extra SMC run of
    the initial policy: `(actions, observations)`, each `(T + 1, FIXED, d)`) and the
    pathwise loss on them: `(policy, params, belief_resample_fn, run_key, fixed, loss)`."""
    policy, params, _, belief_resample_fn, _ = reference_policy("recurrent")
    key = random.key(23)
    run_key, fixed_key = random.split(key)
    smc_key, trace_key = random.split(fixed_key)
    history_states, belief_states, belief_infos, _ = run_smc(
        policy, params, belief_resample_fn, smc_key)
    traced, _, _ = backward_tracing(trace_key, history_states, belief_states, belief_infos)
    fixed = (traced.actions[:, :FIXED], traced.observations[:, :FIXED])

    def loss(p):
        return -jnp.mean(policy.pathwise_log_prob(fixed[0], fixed[1], p))

    return policy, params, belief_resample_fn, run_key, fixed, loss


def main(path):
    policy, params, belief_resample_fn, run_key, fixed, loss = setup()
    fixed_actions, fixed_observations = fixed

    def one_run(key):
        smc_key, mcmc_key, batch_key = random.split(key, 3)
        history_states, belief_states, _, _ = run_smc(policy, params, belief_resample_fn,
                                                      smc_key)
        sampled = backward_sampled(policy, params, history_states, belief_states, mcmc_key)
        learner, loss_mean = fit_pass(policy, adam(params), sampled, batch_key)
        return loss_mean, policy.entropy(learner.params), loss(learner.params)

    chunk = jax.jit(jax.vmap(one_run))
    runs = [chunk(keys) for keys in random.split(run_key, RUNS).reshape(-1, CHUNK)]
    names = ["loss_mean", "entropy_after", "fixed_loss_after"]
    out = {
        "source": "github.com/Sahel13/particle-pomdp (MIT): smc, mcmc_backward_sampling, "
                  "backward_tracing, batch_data, train_recurrent_neural_gauss_policy_pathwise, "
                  "optax.adam, on the recurrent policy of smc_fixture.py; jax " + jax.__version__,
        "policy_fixture": "smc_reference.json",
        "fit": {"learning_rate": LR, "batch_size": BATCH, "runs": RUNS},
        "initial": {"entropy": float(policy.entropy(params)),
                    "fixed_loss": float(loss(params))},
        "fixed_paths": {"count": FIXED,  # slot-major: (T + 1, count, d), as the port's Paths
                        "actions": np.asarray(fixed_actions, np.float64).ravel().tolist(),
                        "observations": np.asarray(fixed_observations,
                                                   np.float64).ravel().tolist()},
    }
    for j, name in enumerate(names):
        v = np.concatenate([np.asarray(r[j], np.float64) for r in runs])
        out[name] = summary(v)
        print(f"{name}: mean {v.mean():.6f}, sd {v.std(ddof=1):.6f}, n {v.size}")
    print("initial:", out["initial"])
    with open(path, "w") as f:
        json.dump(out, f)
    print(f"wrote {path}")


if __name__ == "__main__":
    main(sys.argv[1])
