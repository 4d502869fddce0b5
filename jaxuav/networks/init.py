"""Orthogonal weight initialisation that stays safe when several seeds are vmapped.

On CPU, XLA runs the LAPACK QR behind `nn.initializers.orthogonal` as a custom call; vmapping
init over seeds batches those calls, and with several batched QRs in one program the process
was seen to hang (jax 0.10, 2-core CPU, FC 128 / RNN 64). Under vmap this initialiser maps
over the seeds one at a time instead, which computes exactly the same values.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp


def orthogonal(scale: float = 1.0):
    base = nn.initializers.orthogonal(scale)

    @jax.custom_batching.custom_vmap
    def draw(key_data: jax.Array, shape_holder: jax.Array) -> jax.Array:
        return base(jax.random.wrap_key_data(key_data), shape_holder.shape, jnp.float32)

    @draw.def_vmap
    def _draw_batched(axis_size, in_batched, key_data, shape_holder):
        keys_batched, holder_batched = in_batched
        holder = shape_holder[0] if holder_batched else shape_holder
        if not keys_batched:
            return draw(key_data, holder), False
        return jax.lax.map(lambda k: draw(k, holder), key_data), True

    def init(key, shape, dtype=jnp.float32):
        return draw(jax.random.key_data(key), jnp.zeros(shape, jnp.float32)).astype(dtype)

    return init
