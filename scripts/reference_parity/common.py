"""Helpers shared by the reference-parity fixture scripts of this folder."""
import json

import jax
import numpy as np
from jax import numpy as jnp, random


def flat(tree, prefix=""):
    """A nested parameter dict as {"a/b/c": leaf} (flax's module paths)."""
    out = {}
    for k, v in tree.items():
        name = f"{prefix}/{k}" if prefix else k
        if isinstance(v, dict):
            out.update(flat(v, name))
        else:
            out[name] = v
    return out


def perturb(params, key, scale):
    """Every leaf plus scale·N(0, 1), kept to values a float32 can hold (the reference
    stores parameters in float32, except the float64 log-std), so that zero biases and
    unit scales cannot hide a layout error and the port holds exactly the same values."""
    leaves, treedef = jax.tree.flatten(params)
    keys = random.split(key, len(leaves))
    leaves = [(x + scale * random.normal(k, x.shape)).astype(jnp.float32).astype(x.dtype)
              for x, k in zip(leaves, keys)]
    return jax.tree.unflatten(treedef, leaves)


def arrays(tree):
    """{name: {"shape", "data" (row-major, float64)}} for every leaf."""
    return {k: {"shape": list(np.shape(v)), "data": np.asarray(v, np.float64).ravel().tolist()}
            for k, v in flat(tree).items()}


def write(path, out, params, loss, grads):
    """The fixture: `out` plus the parameters, the loss and its gradients."""
    out = dict(out, params=arrays(params), loss=float(loss), grads=arrays(grads))
    with open(path, "w") as f:
        json.dump(out, f)
    print(f"wrote {path}: loss {out['loss']:.6f}, log-probs {out['log_probs']}")
    for k, v in flat(params).items():
        print(k, np.shape(v), v.dtype)


def keep_gradient():
    """An optax transformation whose state is the last gradient it was handed and whose
    update is zero: run through it, a reference training step leaves the parameters alone
    and its gradient can be read back from the optimiser state."""
    import optax
    return optax.GradientTransformation(
        init=lambda params: jax.tree.map(jnp.zeros_like, params),
        update=lambda grads, state, params=None: (jax.tree.map(jnp.zeros_like, grads),
                                                  grads))


def write_sac_step(path, out, params, critic_step, policy_step, critic_eps, policy_eps):
    """A SAC fixture: `out` plus the actor, critic and target parameters
    (`params = (policy, critic, target)`, the critic's as `critic.init` returns them), the
    loss and gradient of the critic and policy steps (`(train state after, loss)` each,
    from states built with `keep_gradient`), and the normals of their samples."""
    (policy_params, critic_params, target_params) = params
    (after_critic, critic_loss), (after_policy, policy_loss) = critic_step, policy_step
    flat_values = lambda v: np.asarray(v, np.float64).ravel().tolist()
    out = dict(
        out,
        critic_eps=flat_values(critic_eps), policy_eps=flat_values(policy_eps),
        critic_loss=float(critic_loss), policy_loss=float(policy_loss),
        policy_params=arrays(policy_params), critic_params=arrays(critic_params["params"]),
        target_params=arrays(target_params["params"]),
        critic_grads=arrays(after_critic.critic_state.opt_state["params"]),
        policy_grads=arrays(after_policy.policy_state.opt_state))
    with open(path, "w") as f:
        json.dump(out, f)
    print(f"wrote {path}: critic loss {out['critic_loss']:.6f}, "
          f"policy loss {out['policy_loss']:.6f}")
    for group in ("policy_params", "critic_params"):
        for k, v in out[group].items():
            print(group, k, v["shape"])


def transition_batch(keys, current, following, action_dim):
    """A batch of B = 5 stored transitions for the SAC fixtures of DVRL and DualSMC: the
    beliefs `current` and `following` (BeliefStates of B rows), uniform actions in
    (-0.9, 0.9) and normal rewards from `keys[0]`, `keys[1]`, two done flags and times
    spread over 0..T-1, as their `POMDPState` (the fields the losses read)."""
    from ppomdp.envs.core import POMDPState
    batch = current.weights.shape[0]
    assert batch == 5, "the done flags and times below are for five transitions"
    return POMDPState(
        states=None, carry=None, observations=None, belief_states=current,
        actions=random.uniform(keys[0], (batch, action_dim), minval=-0.9, maxval=0.9),
        next_states=None, next_carry=None, next_observations=None,
        next_belief_states=following, rewards=random.normal(keys[1], (batch,)),
        total_rewards=None, time_idxs=jnp.array([0, 7, 29, 13, 28], jnp.int32),
        done_flags=jnp.array([0.0, 0.0, 1.0, 0.0, 1.0]))


def joint_state(sample_and_log_prob, policy, critic, params):
    """Their squashed-policy sampler (`sample_and_log_prob` from a method's utils, bound to
    `policy` and the tanh bijector) and their `JointTrainState` over `params = (policy,
    critic, target)`, with optimisers that keep the gradients they are handed."""
    from functools import partial
    from distrax import Block
    from flax.training.train_state import TrainState
    from baselines.common import JointTrainState
    from ppomdp.bijector import Tanh
    policy_params, critic_params, target_params = params
    apply_policy = partial(sample_and_log_prob, network=policy,
                           bijector=Block(Tanh(), ndims=1))
    return apply_policy, JointTrainState(
        TrainState.create(apply_fn=apply_policy, params=policy_params, tx=keep_gradient()),
        TrainState.create(apply_fn=critic.apply, params=critic_params, tx=keep_gradient()),
        target_params)


def summary(x):
    """The moments of a sample that a two-sample comparison needs: its size, mean and
    variance (ddof = 1), and the mean and variance of its absolute deviations from its
    median (the Brown–Forsythe test of equal spreads reads those through Welch's t)."""
    x = np.asarray(x, np.float64)
    deviations = np.abs(x - np.sort(x)[len(x) // 2])
    return {"n": len(x), "mean": float(x.mean()), "var": float(x.var(ddof=1)),
            "spread_mean": float(deviations.mean()),
            "spread_var": float(deviations.var(ddof=1))}


def perturbed_critics(critic_params, keys):
    """A critic's initial parameters perturbed (scale 0.3, `keys[0]`) and a target critic
    of its own, perturbed again from it (scale 0.1, `keys[1]`), so that the online and
    target critics differ in every parameter: `(critic_params, target_params)`."""
    critic_params = perturb(critic_params, keys[0], 0.3)
    return critic_params, perturb(critic_params, keys[1], 0.1)


def belief_batch_fields(current, following, state, mean, log_std, q):
    """The fixture entries of a batch of belief transitions (DVRL's and DualSMC's): the
    current and next beliefs, the stored transitions of `state` (`transition_batch`), and
    the actor's `(mean, log_std)` and the critic's `q` on them (float64, row-major)."""
    values = lambda x: np.asarray(x, np.float64).ravel().tolist()
    return {
        "particles": values(current.particles), "weights": values(current.weights),
        "next_particles": values(following.particles),
        "next_weights": values(following.weights),
        "actions": values(state.actions), "rewards": values(state.rewards),
        "done": values(state.done_flags), "time": values(state.time_idxs),
        "mean": values(mean), "log_std": values(log_std), "q": values(q),
    }
