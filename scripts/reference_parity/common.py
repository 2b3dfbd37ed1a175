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
