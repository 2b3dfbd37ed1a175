#!/usr/bin/env python3
"""Known answers in distribution for whole short DVRL and DualSMC training runs from the
authors' JAX code.

The single pieces of a run are checked elsewhere: the networks, losses and gradient steps
on shared weights (`dvrl_fixture.py`, `dsmc_fixture.py`), DualSMC's planner
(`dsmc_planner_fixture.py`), the episode collection (`baseline_collect_fixture.py`) and
the evaluation (`baseline_eval_fixture.py`). This script checks what joins them, their
drivers' loop (`experiments/{dvrl,dsmc}_experiment.py`, the same loop in both;
BASELINES.md §3.8): one seeding episode of uniform random actions inserted into a brax
`UniformSamplingQueue` (a FIFO queue of transitions sampled uniformly with replacement),
then for each counted episode `g = T, 2T, …` while `g < TOTAL`: `train = g >
LEARNING_STARTS`; one `pomdp_rollout` (random actions unless `train`) inserted into the
queue; if `train`, `G` batches sampled from the queue, each taken by one of their
`gradient_step`s (the critic's Adam step, the actor's on the updated critic, the Polyak
blend). One `optax.adam` state per network lasts the whole run. The loop is theirs, line
for line, with the driver's settings replaced by the small ones below (a queue of 100
transitions, so it wraps; learning rates and τ large enough that four learning episodes
move the networks measurably) and a single evaluation after the last episode. DualSMC's
learning episodes are collected by its planner as the reference runs it (W⁰ = 1, P = M,
K = `PLANNER_STEPS`).

Each of `RUNS` runs starts from the networks of the method's parity fixture
(`dvrl_fixture.py`: their `PolicyNetwork` and twin `CriticNetwork` on four-particle
light-dark-2d beliefs; `dsmc_fixture.py`: their particle-set `PolicyNetwork` and single
state critic), every parameter perturbed and a target critic of its own, with its own key,
and records:

* `return_final`: the mean return of `EVAL_RUNS` deterministic rollouts of their
  `policy_evaluation` after the last episode;
* `train_return`: the mean return of the counted episodes (the random ones included);
* `critic_loss`, `actor_loss`: the losses their `gradient_step` returns, averaged over the
  run's steps;
* `q_fixed`, `target_q_fixed`: the online and the target critic (both heads), averaged
  over the parity fixture's five fixed transitions (current belief, or DualSMC's hot
  particle of its one-hot belief; stored action and time);
* `policy_mean_fixed`, `policy_log_std_fixed`: the policy's mean and log-std on those
  beliefs, averaged;
* `displacement_policy`, `displacement_critic`, `displacement_target`: the squared distance
  each network's parameters moved from where the run started.

It writes each statistic's moments over the runs (`common.summary`). The Rust tests
`a_short_{dvrl,dsmc}_run_matches_the_reference_in_distribution`
(baselines/tests/networks.rs) train 64 runs each with `baselines::train::train` from the
same networks and settings and compare every statistic by Welch's t. This script only
calls the authors' library; it needs their package (github.com/Sahel13/particle-pomdp,
MIT) importable, e.g.

    PYTHONPATH=/path/to/particle-pomdp JAX_PLATFORMS=cpu \\
        python3 baseline_run_fixture.py dvrl|dsmc \\
        ../../baselines/tests/data/{dvrl,dsmc}_run_reference.json [runs]
"""
import json
import sys
import time

import jax
import numpy as np
import optax
from brax.training.replay_buffers import UniformSamplingQueue
from flax.training.train_state import TrainState
from jax import numpy as jnp, random

import dsmc_fixture
import dvrl_fixture
import slac_fixture
from baselines.common import JointTrainState
from baselines.dsmc import dsmc as dsmc_method, utils as dsmc_utils
from baselines.dvrl import dvrl as dvrl_method, utils as dvrl_utils
from baselines.slac import slac as slac_method, utils as slac_utils
from common import joint_state, summary, transition_batch

RUNS, EVAL_RUNS = int(sys.argv[3]) if len(sys.argv) > 3 else 200, 256
BUFFER = 100  # transitions (SLAC: ⌊BUFFER / T⌋ whole episodes, as its driver sizes it)
POLICY_LR, CRITIC_LR, TAU = 3e-3, 1e-2, 0.05
ALPHA, GAMMA = dvrl_fixture.ALPHA, dvrl_fixture.GAMMA
PLANNER_STEPS = 2  # DualSMC's K; its planner runs with P = M particles, as the reference's

env = dvrl_fixture.env
T = env.num_time_steps


class Dvrl:
    """DVRL's pieces for the loop: its fixture, its batches (transitions), its schedule
    (counted episodes g = T..7T: three random, four learning), its rollout, gradient step
    and evaluation, and its networks read on the fixed transitions."""
    fixture, utils, M = dvrl_fixture, dvrl_utils, dvrl_fixture.M
    BATCH, NUM_BATCHES, QUEUE = 32, 8, BUFFER
    LEARNING_STARTS, TOTAL = 3 * T, 7 * T + 1
    eval_extra = {}

    def __init__(self, policy, critic):
        self.policy, self.critic = policy, critic

    belief = staticmethod(dvrl_fixture.belief)

    @classmethod
    def fixed(cls, keys):
        """The parity fixture's five transitions as the networks read them: `(critic
        inputs, policy inputs)`."""
        current, following = cls.belief(keys[5]), cls.belief(keys[6])
        state = transition_batch(keys[7:9], current, following, env.action_dim)
        return cls.inputs(current, state.actions, state.time_idxs)

    @staticmethod
    def inputs(current, actions, time_idxs):
        return (current.particles, current.weights, actions, time_idxs), \
            (current.particles, current.weights)

    def rollout(self, key, train_state, random_actions):
        return dvrl_method.pomdp_rollout(key, env, train_state.policy_state, self.M,
                                         random_actions)

    def step(self, key, train_state, batch):
        """Their `gradient_step`: `(state, critic loss, policy loss)`."""
        train_state, policy_loss, critic_loss = dvrl_method.gradient_step(
            key, train_state, batch, ALPHA, GAMMA, TAU)
        return train_state, critic_loss, policy_loss

    def read(self, train_state, fixed):
        """The online and target critics' values and the policy's `(mean, log σ)` on
        `fixed`."""
        critic_inputs, policy_inputs = fixed
        q = lambda params: self.critic.apply(params, *critic_inputs)
        mean, log_std = self.policy_outputs(train_state.policy_state.params, policy_inputs)
        return q(train_state.critic_state.params), q(train_state.critic_target_params), \
            mean, log_std

    def policy_outputs(self, params, policy_inputs):
        return self.policy.apply({"params": params}, *policy_inputs)


class Dsmc(Dvrl):
    """DualSMC's pieces, as `Dvrl`'s: its planner collects the learning episodes (W⁰ = 1,
    P = M, K = PLANNER_STEPS, as the reference runs it), its policy reads the raw
    particles, its critic the state (the hot particle of the fixed one-hot beliefs)."""
    fixture, utils, M = dsmc_fixture, dsmc_utils, dsmc_fixture.M

    belief = staticmethod(dsmc_fixture.one_hot_belief)

    @staticmethod
    def inputs(current, actions, time_idxs):
        hot = current.particles[jnp.arange(current.weights.shape[0]),
                                jnp.argmax(current.weights, axis=-1)]
        return (hot, actions, time_idxs), (current.particles,)

    def rollout(self, key, train_state, random_actions):
        return dsmc_method.pomdp_rollout(key, env, train_state, self.M, self.M,
                                         PLANNER_STEPS, ALPHA, GAMMA, random_actions)

    def step(self, key, train_state, batch):
        train_state, critic_loss, policy_loss = dsmc_method.gradient_step(
            key, train_state, batch, ALPHA, GAMMA, TAU)
        return train_state, critic_loss, policy_loss


class Slac(Dvrl):
    """SLAC's pieces, as `Dvrl`'s: whole episodes in the queue (⌊BUFFER / T⌋ of them) and
    in its batches, one gradient step per learning episode (its driver's), so a longer
    schedule (g = T..13T: one random, twelve learning); its GRU policy reads the
    observation histories of the parity fixture's two episodes from the zero carry, its
    critics the hot particles of their one-hot beliefs."""
    fixture, utils, M = slac_fixture, slac_utils, slac_fixture.M
    BATCH, NUM_BATCHES, QUEUE = 4, 1, BUFFER // T
    LEARNING_STARTS, TOTAL = T, 13 * T + 1

    def __init__(self, policy, critic):
        super().__init__(policy, critic)
        self.eval_extra = {"policy_network": policy}

    @staticmethod
    def fixed(keys):
        """The parity fixture's episodes, slots 0..T: `((hot states, actions, times),
        observations)`, the critics' inputs flattened time-major."""
        z, x, w, state = slac_fixture.batch(keys)
        steps = state.actions.shape[0]
        hot = jnp.take_along_axis(x[:steps], jnp.argmax(w[:steps], -1)[..., None, None],
                                  axis=2)[:, :, 0]
        flat = lambda a: jnp.reshape(a, (-1,) + a.shape[2:])
        return (flat(hot), flat(state.actions), flat(state.time_idxs)), z[:steps]

    def rollout(self, key, train_state, random_actions):
        return slac_method.pomdp_rollout(key, env, train_state.policy_state, self.policy,
                                         self.M, random_actions)

    def step(self, key, train_state, batch):
        train_state, policy_loss, critic_loss = slac_method.gradient_step(
            key, train_state, self.policy, batch, ALPHA, GAMMA, TAU)
        return train_state, critic_loss, policy_loss

    def policy_outputs(self, params, z):
        """`(mean, log σ)` along the observation histories `z` (time-major) from the zero
        carry."""
        carry, means, log_stds = self.policy.reset(z.shape[1]), [], []
        for z_t in z:
            carry, mean, log_std = self.policy.apply({"params": params}, carry, z_t)
            means.append(mean)
            log_stds.append(log_std)
        return jnp.stack(means), jnp.stack(log_stds)


METHODS = {"dvrl": Dvrl, "dsmc": Dsmc, "slac": Slac}


def squared_distance(a, b):
    return float(sum(jnp.sum((x - y) ** 2) for x, y in
                     zip(jax.tree.leaves(a), jax.tree.leaves(b))))


def one_run(key, method, loop, params, fixed):
    """One run of the driver's loop for `method` from `params` with `loop = (apply_policy,
    policy_tx, critic_tx, queue)`, built once so that their jitted functions compile
    once; the run's statistics."""
    apply_policy, policy_tx, critic_tx, queue = loop
    # DualSMC's gradient_step donates its train state: start from copies.
    policy_params, critic_params, target_params = jax.tree.map(jnp.copy, params)
    train_state = JointTrainState(
        TrainState.create(apply_fn=apply_policy, params=policy_params, tx=policy_tx),
        TrainState.create(apply_fn=method.critic.apply, params=critic_params, tx=critic_tx),
        target_params)
    policy_params, critic_params, target_params = params

    key, init_key = random.split(key)
    states = method.rollout(init_key, train_state, True)
    key, buffer_key = random.split(key)
    buffer_state = queue.insert(queue.init(buffer_key), states)

    episode_returns, critic_losses, policy_losses = [], [], []
    for global_step in range(T, method.TOTAL, T):
        train = global_step > method.LEARNING_STARTS
        key, sub_key = random.split(key)
        states = method.rollout(sub_key, train_state, not train)
        episode_returns.append(float(jnp.sum(states.rewards)))
        buffer_state = queue.insert(buffer_state, states)
        if train:
            for _ in range(method.NUM_BATCHES):
                buffer_state, batch = queue.sample(buffer_state)
                key, train_key = random.split(key)
                train_state, critic_loss, policy_loss = method.step(train_key, train_state,
                                                                    batch)
                critic_losses.append(float(critic_loss))
                policy_losses.append(float(policy_loss))
    learning = len(range(method.LEARNING_STARTS + T, method.TOTAL, T))
    assert len(critic_losses) == learning * method.NUM_BATCHES, len(critic_losses)

    key, eval_key = random.split(key)
    rewards, *_ = method.utils.policy_evaluation(
        rng_key=eval_key, num_time_steps=T, num_trajectory_samples=EVAL_RUNS,
        num_belief_particles=method.M, init_dist=env.init_dist,
        belief_prior=env.belief_prior, policy_state=train_state.policy_state,
        trans_model=env.trans_model, obs_model=env.obs_model, reward_fn=env.reward_fn,
        **method.eval_extra)
    assert rewards.shape == (T + 1, EVAL_RUNS), rewards.shape

    q, target_q, mean, log_std = method.read(train_state, fixed)
    return {
        "return_final": float(jnp.mean(jnp.sum(rewards, axis=0))),
        "train_return": float(np.mean(episode_returns)),
        "critic_loss": float(np.mean(critic_losses)),
        "actor_loss": float(np.mean(policy_losses)),
        "q_fixed": float(jnp.mean(q)),
        "target_q_fixed": float(jnp.mean(target_q)),
        "policy_mean_fixed": float(jnp.mean(mean)),
        "policy_log_std_fixed": float(jnp.mean(log_std)),
        "displacement_policy": squared_distance(train_state.policy_state.params, policy_params),
        "displacement_critic": squared_distance(train_state.critic_state.params, critic_params),
        "displacement_target": squared_distance(train_state.critic_target_params,
                                                target_params),
    }


def main(name, path):
    kind = METHODS[name]
    keys = kind.fixture.fixture_keys()
    policy, critic, params = kind.fixture.networks(keys)
    method, fixed = kind(policy, critic), kind.fixed(keys)

    apply_policy, train_state = joint_state(kind.utils.policy_sample_and_log_prob, policy,
                                            critic, params)
    # The driver's queue, with its prototype entry from one rollout.
    prototype = method.rollout(random.key(0), train_state, True)
    queue = UniformSamplingQueue(max_replay_size=kind.QUEUE,
                                 dummy_data_sample=jax.tree.map(lambda x: x[0], prototype),
                                 sample_batch_size=kind.BATCH)
    queue.insert_internal = jax.jit(queue.insert_internal)
    queue.sample_internal = jax.jit(queue.sample_internal)
    loop = (apply_policy, optax.adam(POLICY_LR), optax.adam(CRITIC_LR), queue)

    runs, start = [], time.time()
    for r in range(RUNS):
        runs.append(one_run(random.key(7000 + r), method, loop, params, fixed))
        if r % 20 == 19:
            print(f"{r + 1} runs, {time.time() - start:.0f} s", flush=True)
    stats = {k: summary([run[k] for run in runs]) for k in runs[0]}
    sizes = {"runs": RUNS, "eval_rollouts": EVAL_RUNS, "horizon": T, "particles": kind.M,
             "buffer_size": BUFFER, "batch_size": kind.BATCH, "num_batches": kind.NUM_BATCHES}
    if name == "dsmc":
        sizes.update(planner_particles=kind.M, planner_steps=PLANNER_STEPS)
    out = {
        "source": f"github.com/Sahel13/particle-pomdp (MIT): the loop of "
                  f"experiments/{name}_experiment.py with baselines.{name} pomdp_rollout, "
                  f"gradient_step, utils.policy_evaluation and brax's UniformSamplingQueue, "
                  f"from the networks of {name}_fixture.py; jax " + jax.__version__,
        "fixture": f"{name}_reference.json",
        "sizes": sizes,
        "learning_starts": kind.LEARNING_STARTS, "total_time_steps": kind.TOTAL,
        "policy_lr": POLICY_LR, "critic_lr": CRITIC_LR, "tau": TAU,
        "alpha": ALPHA, "gamma": GAMMA,
        "statistics": stats,
    }
    print({k: round(v["mean"], 4) for k, v in stats.items()})
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print(f"wrote {path}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
