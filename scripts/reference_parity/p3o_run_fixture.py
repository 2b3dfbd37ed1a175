#!/usr/bin/env python3
"""Known answers in distribution for whole short P3O runs from the authors' JAX code.

`p3o_iteration_fixture.py` pins the law of one iteration of Algorithm 1 from a fixed policy
and fresh Adam moments. This script runs ITERATIONS iterations in a row, as the training
loops of their drivers do: one `TrainState` (`optax.adam(LR)`) for the whole run, so the
Adam moments and step count carry over from one iteration to the next; each iteration's
`smc` runs with the policy the previous one fitted; after every iteration,
`policy_evaluation` of the fitted policy with deterministic actions (their drivers'
evaluation, EVAL_TRAJECTORIES trajectories in place of 1024). It starts every run from the
perturbed small policy of `smc_fixture.py`, on light-dark-2d with that fixture's SMC
settings:

* `recurrent` (`experiments/p3o_recurrent_experiment.py`): the iteration fixture's loop
  body (multinomial inner resampling, `mcmc_backward_sampling`, minibatches of BATCH
  paths);
* `attention` (`experiments/p3o_attention_experiment.py`): systematic inner resampling,
  `backward_tracing`, `prepare_trajectories` (every traced belief resampled afresh and
  paired with the action that follows it) and `train_attention_policy` on minibatches of
  ATTENTION_BATCH pairs.

For each of RUNS independent runs it records:

* `log_z_K` (K = 1..ITERATIONS): iteration K's log-normalising constant;
* `return_K`: the average return of the evaluation after iteration K;
* `entropy_final`: their `policy.entropy` of the final parameters;
* `fixed_loss_final`: the final policy's loss on fixed data: for `recurrent` the 16 paths
  that `p3o_iteration_fixture.py` stores (rebuilt by its `setup`), for `attention`
  FIXED_PAIRS (belief, action) pairs spread over the time steps of one extra traced run,
  stored here;
* `displacement_final`: the squared distance the parameters moved from the initial
  policy's, summed over every parameter (this one tells an Adam state kept for the run
  from fresh moments every iteration).

It writes each statistic's moments (`common.summary`). The Rust tests
`a_short_p3o_run_matches_the_reference_in_distribution` and
`a_short_p3o_run_with_the_attention_policy_matches_the_reference_in_distribution`
(p3o/src/nets/tests.rs) run `p3o::train::train_from` from the same policy and compare
them by Welch's t. This script only calls the authors' library; it needs their package
(github.com/Sahel13/particle-pomdp, MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu \\
        python3 p3o_run_fixture.py recurrent ../../p3o/tests/data/p3o_run_reference.json
    (likewise `attention` → p3o_attention_run_reference.json)
"""
import sys

import jax

jax.config.update("jax_enable_x64", True)  # as every P3O driver of the reference does

import json

import numpy as np
from jax import numpy as jnp, random

from ppomdp.envs.pomdps import LightDark2DEnv
from ppomdp.policy.attention import train_attention_policy
from ppomdp.smc import backward_tracing
from ppomdp.smc.utils import systematic_resampling
from ppomdp.utils import batch_data, policy_evaluation, prepare_trajectories

from common import summary
from p3o_iteration_fixture import BATCH, LR, adam, backward_sampled, fit_pass, run_smc, setup
from smc_fixture import M, reference_policy

ITERATIONS, RUNS, CHUNK, EVAL_TRAJECTORIES = 4, 200, 25, 256
ATTENTION_BATCH, FIXED_PAIRS = 32, 16


def traced_pairs(policy, params, key):
    """The attention driver's training data from one SMC run: `smc` (their attention
    driver's systematic inner resampling), `backward_tracing` and `prepare_trajectories`:
    `(actions, particles, weights)`, T·N pairs."""
    smc_key, trace_key, prepare_key = random.split(key, 3)
    history_states, belief_states, belief_infos, log_z = run_smc(
        policy, params, systematic_resampling, smc_key)
    traced_history, traced_belief, _ = backward_tracing(
        trace_key, history_states, belief_states, belief_infos)
    return prepare_trajectories(prepare_key, traced_history.actions, traced_belief), log_z


def attention_fit_pass(policy, learner, pairs, key):
    """One pass of the attention driver's fit: `batch_data` minibatches of
    ATTENTION_BATCH pairs, each a step of `train_attention_policy`."""
    actions, particles, weights = pairs
    for batch in batch_data(key, actions.shape[0], ATTENTION_BATCH):
        learner, _ = train_attention_policy(
            learner=learner, policy=policy, actions=actions[batch],
            particles=particles[batch], weights=weights[batch])
    return learner


def attention_setup():
    """The attention policy of `smc_fixture.py` and FIXED_PAIRS fixed (belief, action)
    pairs, spread over the time steps of one extra traced SMC run of it, with the
    per-pair loss on them: `(policy, params, fixed, loss)`."""
    policy, params, _, _, _ = reference_policy("attention")
    (actions, particles, weights), _ = traced_pairs(policy, params, random.key(31))
    chosen = np.arange(FIXED_PAIRS) * (actions.shape[0] // FIXED_PAIRS)
    fixed = (actions[chosen], particles[chosen], weights[chosen])

    def loss(p):
        return -jnp.mean(policy.log_prob(fixed[0], fixed[1], fixed[2], p))

    return policy, params, fixed, loss


def main(kind, path):
    env = LightDark2DEnv
    if kind == "recurrent":
        policy, params, belief_resample_fn, _, _, loss = setup()

        def fit(key, learner):
            smc_key, mcmc_key, batch_key = random.split(key, 3)
            history_states, belief_states, _, log_z = run_smc(
                policy, learner.params, belief_resample_fn, smc_key)
            sampled = backward_sampled(policy, learner.params, history_states,
                                       belief_states, mcmc_key)
            learner, _ = fit_pass(policy, learner, sampled, batch_key)
            return learner, log_z
    else:
        policy, params, fixed, loss = attention_setup()

        def fit(key, learner):
            pairs_key, batch_key = random.split(key)
            pairs, log_z = traced_pairs(policy, learner.params, pairs_key)
            return attention_fit_pass(policy, learner, pairs, batch_key), log_z

    def iteration(carry, _):
        key, learner = carry
        key, fit_key, eval_key = random.split(key, 3)
        learner, log_z = fit(fit_key, learner)
        rewards, *_ = policy_evaluation(
            rng_key=eval_key, num_time_steps=env.num_time_steps,
            num_trajectory_samples=EVAL_TRAJECTORIES, num_belief_particles=M,
            init_dist=env.init_dist, belief_prior=env.belief_prior, policy=policy,
            policy_params=learner.params, trans_model=env.trans_model,
            obs_model=env.obs_model, reward_fn=env.reward_fn, stochastic=False)
        return (key, learner), (log_z, jnp.mean(jnp.sum(rewards, axis=0)))

    def one_run(key):
        (_, learner), (log_zs, returns) = jax.lax.scan(
            iteration, (key, adam(params)), None, length=ITERATIONS)
        moved = jax.tree.map(lambda a, b: jnp.sum((a.astype(jnp.float64) - b) ** 2),
                             learner.params, params)
        return (*log_zs, *returns, policy.entropy(learner.params), loss(learner.params),
                sum(jax.tree.leaves(moved)))

    chunk = jax.jit(jax.vmap(one_run))
    keys = random.split(random.key(29), RUNS).reshape(-1, CHUNK)
    runs = []
    for j, chunk_keys in enumerate(keys):
        runs.append(jax.block_until_ready(chunk(chunk_keys)))
        print(f"chunk {j + 1} of {len(keys)} done", flush=True)
    names = ([f"log_z_{k}" for k in range(1, ITERATIONS + 1)]
             + [f"return_{k}" for k in range(1, ITERATIONS + 1)]
             + ["entropy_final", "fixed_loss_final", "displacement_final"])
    run = {"learning_rate": LR, "iterations": ITERATIONS,
           "eval_trajectories": EVAL_TRAJECTORIES, "runs": RUNS}
    if kind == "recurrent":
        out = {
            "source": "github.com/Sahel13/particle-pomdp (MIT): smc, mcmc_backward_sampling, "
                      "batch_data, train_recurrent_neural_gauss_policy_pathwise, optax.adam "
                      "(one state for the run), policy_evaluation, on the recurrent policy "
                      "of smc_fixture.py; jax " + jax.__version__,
            "policy_fixture": "smc_reference.json",
            "fixed_paths_fixture": "p3o_iteration_reference.json",
            "run": dict(run, batch_size=BATCH),
        }
    else:
        values = lambda x: np.asarray(x, np.float64).ravel().tolist()
        out = {
            "source": "github.com/Sahel13/particle-pomdp (MIT): smc, backward_tracing, "
                      "prepare_trajectories, batch_data, train_attention_policy, optax.adam "
                      "(one state for the run), policy_evaluation, on the attention policy "
                      "of smc_fixture.py; jax " + jax.__version__,
            "policy_fixture": "smc_attention_reference.json",
            "run": dict(run, batch_size=ATTENTION_BATCH),
            "initial": {"entropy": float(policy.entropy(params)),
                        "fixed_loss": float(loss(params))},
            "fixed_pairs": {"count": FIXED_PAIRS, "actions": values(fixed[0]),
                            "particles": values(fixed[1]), "weights": values(fixed[2])},
        }
    for j, name in enumerate(names):
        v = np.concatenate([np.asarray(r[j], np.float64) for r in runs])
        out[name] = summary(v)
        print(f"{name}: mean {v.mean():.6f}, sd {v.std(ddof=1):.6f}, n {v.size}")
    with open(path, "w") as f:
        json.dump(out, f)
    print(f"wrote {path}")


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("recurrent", "attention"):
        sys.exit("usage: p3o_run_fixture.py recurrent|attention OUT.json")
    main(sys.argv[1], sys.argv[2])
