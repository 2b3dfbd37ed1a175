#!/usr/bin/env python3
"""Known distributions for the nested SMC, trajectory extraction and evaluation, from the
authors' JAX implementation.

The other fixtures of this folder pin single network calls, which are deterministic. The
SMC is random, so the two implementations can only agree in distribution: with the same
policy parameters, every statistic of a run has the same law in both, whatever the random
streams. This script builds the authors' recurrent or attention policy at small sizes with
every parameter perturbed (as `recurrent_fixture.py` and `attention_fixture.py` do), and on
their light-dark-2d task (T = 30) records, over independent repetitions:

* `log_z`: the log-normalising constant of `smc` (N outer, M inner particles, systematic
  outer resampling; inner resampling as their drivers do: multinomial for the recurrent
  policy, which is backward-sampled, systematic for the attention policy);
* `tracing_action`, `tracing_obs_sq`: of the N paths `backward_tracing` draws from that
  run (final particles resampled systematically), the mean action component over slots
  1..T, and the mean squared norm of the last observation;
* `mcmc_action`, `mcmc_obs_sq` (recurrent policy only; belief policies only trace): the same
  of the paths that `mcmc_backward_sampling` draws from that run;
* `eval_returns`: the per-trajectory returns of `policy_evaluation` with deterministic
  actions (their reward convention).

The Rust tests `the_nested_smc_matches_the_reference_in_distribution` and
`the_nested_smc_with_a_belief_policy_matches_the_reference_in_distribution`
(p3o/src/nets/tests.rs) repeat each with the port and compare by Welch's t. This script
only calls the authors' library; it needs their package (github.com/Sahel13/particle-pomdp,
MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu \
        python3 smc_fixture.py recurrent ../../p3o/tests/data/smc_reference.json
    (likewise `attention` → smc_attention_reference.json)
"""
import sys

import jax

jax.config.update("jax_enable_x64", True)  # as every P3O driver of the reference does

import json

import numpy as np
from jax import numpy as jnp, random
from distrax import Block
from flax.linen.initializers import constant

from ppomdp.bijector import Tanh
from ppomdp.policy.arch import AttentionEncoder, GRUEncoder, NeuralGaussDecoder
from ppomdp.policy.attention import create_attention_policy
from ppomdp.policy.gauss import create_recurrent_neural_gauss_policy
from ppomdp.smc import smc, backward_tracing, mcmc_backward_sampling
from ppomdp.smc.utils import multinomial_resampling, systematic_resampling
from ppomdp.utils import policy_evaluation
from ppomdp.envs.pomdps import LightDark2DEnv

from common import arrays, flat, perturb

N, M, MULT, ETA, LAMBDA = 32, 16, 2, 0.05, 0.001
RUNS, CHUNK, EVAL_TRAJECTORIES = 400, 50, 4096
DENSE, RECURRENT, DECODER, INIT_STD = (16, 12), (8, 6), (16, 10), 0.7
HIDDEN, ATTENTION, OUTPUT, HEADS = 12, 8, 10, 2


def reference_policy(kind):
    """Their recurrent or attention policy at the small sizes above, every parameter
    perturbed: `(policy, params, sizes, belief_resample_fn, (run_key, eval_key))`, the
    inner resampler being their driver's for that policy. `p3o_iteration_fixture.py`
    trains the recurrent one."""
    env = LightDark2DEnv
    decoder = NeuralGaussDecoder(decoder_sizes=DECODER, output_dim=env.action_dim,
                                 init_log_std=constant(np.log(INIT_STD)))
    key = random.key(11)
    key, init_key, perturb_key, run_key, eval_key = random.split(key, 5)
    if kind == "recurrent":
        encoder = GRUEncoder(feature_fn=lambda x: x, dense_sizes=DENSE,
                             recurr_sizes=RECURRENT, use_layer_norm=True)
        policy = create_recurrent_neural_gauss_policy(encoder, decoder, Block(Tanh(), ndims=1))
        params = policy.init(rng_key=init_key, obs_dim=env.obs_dim,
                             action_dim=env.action_dim, batch_dim=N)
        sizes = {"d_obs": env.obs_dim, "dense": DENSE, "recurrent": RECURRENT}
        belief_resample_fn = multinomial_resampling  # their driver's, with backward sampling
    else:
        encoder = AttentionEncoder(feature_fn=env.feature_fn, hidden_size=HIDDEN,
                                   attention_size=ATTENTION, output_dim=OUTPUT,
                                   num_heads=HEADS)
        policy = create_attention_policy(encoder, decoder, Block(Tanh(), ndims=1))
        params = policy.init(rng_key=init_key, particle_dim=env.state_dim,
                             action_dim=env.action_dim, batch_size=N, num_particles=M)
        sizes = {"d_feature": env.state_dim, "hidden": HIDDEN, "attention": ATTENTION,
                 "output": OUTPUT, "heads": HEADS}
        belief_resample_fn = systematic_resampling  # their attention driver's
    # A mild perturbation and tempering keep the outer weights alive (final ESS ≈ 10 of 32),
    # so that the extracted paths are not one path repeated.
    params = perturb(params, perturb_key, 0.1)
    return policy, params, sizes, belief_resample_fn, (run_key, eval_key)


def main(kind, path):
    env = LightDark2DEnv
    policy, params, sizes, belief_resample_fn, (run_key, eval_key) = reference_policy(kind)

    def one_run(key):
        smc_key, mcmc_key, trace_key = random.split(key, 3)
        history_states, belief_states, belief_infos, log_z = smc(
            rng_key=smc_key, num_time_steps=env.num_time_steps, num_history_particles=N,
            num_belief_particles=M, belief_prior=env.belief_prior, policy_prior=policy,
            policy_prior_params=params, trans_model=env.trans_model,
            obs_model=env.obs_model, reward_fn=env.reward_fn, slew_rate_penalty=LAMBDA,
            tempering=ETA, history_resample_fn=systematic_resampling,
            belief_resample_fn=belief_resample_fn)
        traced, _, _ = backward_tracing(trace_key, history_states, belief_states, belief_infos)

        def stats(p):  # actions, observations: (T + 1, S, d)
            return (jnp.mean(p.actions[1:]),
                    jnp.mean(jnp.sum(p.observations[-1] ** 2, axis=-1)))

        if kind != "recurrent":  # belief policies only trace (their attention driver)
            return (log_z, *stats(traced))
        sampled, _ = mcmc_backward_sampling(
            rng_key=mcmc_key, num_samples=N * MULT, policy_prior=policy,
            policy_prior_params=params, trans_model=env.trans_model,
            reward_fn=env.reward_fn, slew_rate_penalty=LAMBDA, tempering=ETA,
            history_states=history_states, belief_states=belief_states)
        return (log_z, *stats(traced), *stats(sampled))

    chunk = jax.jit(jax.vmap(one_run))
    runs = [chunk(keys) for keys in random.split(run_key, RUNS).reshape(-1, CHUNK)]
    names = ["log_z", "tracing_action", "tracing_obs_sq", "mcmc_action", "mcmc_obs_sq"]
    columns = {name: np.concatenate([np.asarray(r[j], np.float64) for r in runs])
               for j, name in enumerate(names[:len(runs[0])])}

    rewards, *_ = policy_evaluation(
        rng_key=eval_key, num_time_steps=env.num_time_steps,
        num_trajectory_samples=EVAL_TRAJECTORIES, num_belief_particles=M,
        init_dist=env.init_dist, belief_prior=env.belief_prior, policy=policy,
        policy_params=params, trans_model=env.trans_model, obs_model=env.obs_model,
        reward_fn=env.reward_fn, stochastic=False)
    columns["eval_returns"] = np.asarray(jnp.sum(rewards, axis=0), np.float64)

    out = {
        "source": "github.com/Sahel13/particle-pomdp (MIT): smc, mcmc_backward_sampling, "
                  "backward_tracing, policy_evaluation, LightDark2DEnv, GRUEncoder, "
                  "AttentionEncoder, NeuralGaussDecoder, Tanh bijector; jax " + jax.__version__,
        "policy": kind,
        "sizes": dict(sizes, d_action=env.action_dim, decoder=DECODER),
        "smc": {"num_history_particles": N, "num_belief_particles": M, "mult": MULT,
                "tempering": ETA, "slew_rate_penalty": LAMBDA},
        "params": arrays(params),
    }
    for name, v in columns.items():
        out[name] = v.tolist()
        print(f"{name}: mean {v.mean():.5f}, sd {v.std(ddof=1):.5f}, n {v.size}")
    with open(path, "w") as f:
        json.dump(out, f)
    print(f"wrote {path}")
    for k, v in flat(params).items():
        print(k, np.shape(v), v.dtype)


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("recurrent", "attention"):
        sys.exit("usage: smc_fixture.py recurrent|attention OUT.json")
    main(sys.argv[1], sys.argv[2])
