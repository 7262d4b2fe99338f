"""Scale-out: batches (sweep configurations, Monte Carlo seeds) split over every visible device.

`sharded_map` places the leading (batch) axis of its inputs on a one-axis `jax.sharding.Mesh`
of all of `jax.devices()` with a `NamedSharding`; a jitted, vmapped function then runs each
device's share where it lies (XLA's SPMD partitioner), with the other inputs replicated. No
scheduler of our own: on one host that is every GPU (or, for testing, CPU "devices" made with
``XLA_FLAGS=--xla_force_host_platform_device_count=N``); on several hosts, call
``jax.distributed.initialize()`` first in every process and `jax.devices()` spans them all (see
the README).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["sharded_map"]


def sharded_map(f, *xs, shard: bool = True):
    """`f(*xs)` with the leading axis of every `xs` split over all visible devices.

    The batch is padded (repeating its last entry) to a multiple of the device count, placed
    with a `jax.sharding.NamedSharding` on a one-axis mesh, and the padding cut off the result.
    `f` must be batched over that axis (a vmapped, jitted function); its other inputs are
    replicated. On one device (or ``shard=False``) this is plain ``f(*xs)``.
    """
    devices = jax.devices()
    n = int(np.shape(xs[0])[0])
    if any(int(np.shape(x)[0]) != n for x in xs):
        raise ValueError(f"sharded_map: every input needs the same leading (batch) size, got "
                         f"{[int(np.shape(x)[0]) for x in xs]}")
    if not shard or len(devices) == 1 or n == 0:
        return f(*[jnp.asarray(x) for x in xs])
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    k = len(devices)
    size = -(-n // k) * k
    mesh = Mesh(np.asarray(devices), ("batch",))
    spec = NamedSharding(mesh, PartitionSpec("batch"))
    padded = [jax.device_put(jnp.concatenate([jnp.asarray(x),
                                              jnp.repeat(jnp.asarray(x)[-1:], size - n, axis=0)]),
                             spec)
              for x in xs]
    out = f(*padded)
    if jax.process_count() > 1:
        # Several hosts (after jax.distributed.initialize): every process gets the whole result.
        from jax.experimental import multihost_utils

        out = multihost_utils.process_allgather(out, tiled=True)
    return jax.tree.map(lambda a: a[:n], out)
