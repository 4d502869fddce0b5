"""The layout of `UAVEnv`'s observation vector, defined once: its blocks, their order and
shapes, the size, and encoding / decoding.

The encoder (`sensing.observe`), the reference controller's decoder and the tests use
`ObsLayout`, and the tests check the numbers in UAVEnv's docstring against it, so the order and
sizes of the blocks are written only here.
Every block is normalised as observed (see UAVEnv's docstring for the scales); `ObsLayout.decode`
gives those normalised numbers back, and `decode_obs` the same in SI units (what the reference
controller and the safety filter read).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxuav.envs.uav.types import EnvParams


class NeighbourSlot(NamedTuple):
    """The fields of neighbour slots with leading shape (...) (typically (N, K))."""

    rel_pos: jax.Array  # (..., 3) other UAV minus this one / sensing radius
    rel_vel: jax.Array  # (..., 3) other UAV minus this one / v_h
    visible: jax.Array  # (...,) 1 = another flying UAV within the sensing radius, 0 = empty


class ObstacleSlot(NamedTuple):
    """The fields of obstacle slots with leading shape (...) (typically (N, L))."""

    to_surface: jax.Array  # (..., 2) horizontal vector to the nearest surface / sensing radius
    surface: jax.Array  # (...,) signed horizontal distance to the surface / sensing radius
    above: jax.Array  # (...,) obstacle height minus own altitude / ceiling
    radius: jax.Array  # (...,) obstacle radius / sensing radius
    visible: jax.Array  # (...,) 1 = surface within the sensing radius, 0 = empty


class ObsBlocks(NamedTuple):
    """One UAV's observation split into its blocks, in order; leading shape (...)."""

    position: jax.Array  # (..., 3) x / (S/2) - 1, y / (S/2) - 1, z / (H/2) - 1
    velocity: jax.Array  # (..., 3) vx / v_h, vy / v_h, vz / v_v
    target_vector: jax.Array  # (..., 3) own target minus position, scaled like the position
    target_direction: jax.Array  # (..., 3) unit vector to own target
    target_distance: jax.Array  # (...,) distance to own target / S
    time_left: jax.Array  # (...,) 1 - t / max_steps
    neighbours: jax.Array  # (..., K, 7) `NeighbourSlot` fields per slot, nearest first
    obstacles: jax.Array  # (..., L, 6) `ObstacleSlot` fields per slot, nearest first
    patch: jax.Array  # (..., P * P) team coverage map around the UAV, 1 = covered
    rays: jax.Array  # (..., R) free horizontal distance / sensing radius per range ray


# Trailing shape of each field of one slot; the widths of a slot are their products.
_NEIGHBOUR_SHAPES = NeighbourSlot(rel_pos=(3,), rel_vel=(3,), visible=())
_OBSTACLE_SHAPES = ObstacleSlot(to_surface=(2,), surface=(), above=(), radius=(), visible=())
_SLOT_SHAPES = {NeighbourSlot: _NEIGHBOUR_SHAPES, ObstacleSlot: _OBSTACLE_SHAPES}


def _width(shapes: NamedTuple) -> int:
    """Numbers in a flat vector of fields with these trailing shapes."""
    return sum(math.prod(shape) for shape in shapes)


def _slices(shapes: NamedTuple) -> dict[str, slice]:
    """Consecutive slices of a flat vector, one per field of shapes (trailing shapes), in order."""
    out, start = {}, 0
    for name, shape in zip(shapes._fields, shapes):
        out[name] = slice(start, start + math.prod(shape))
        start = out[name].stop
    return out


def _split(x: jax.Array, shapes: NamedTuple) -> NamedTuple:
    """x (..., total width) -> fields of type(shapes), each (..., *its shape)."""
    if x.shape[-1] != _width(shapes):
        raise ValueError(f"{type(shapes).__name__}: last axis is {x.shape[-1]}, expected "
                         f"{_width(shapes)}")
    lead = x.shape[:-1]
    return type(shapes)(*(x[..., s].reshape(lead + shape)
                          for s, shape in zip(_slices(shapes).values(), shapes)))


def _join(fields: NamedTuple, shapes: NamedTuple) -> jax.Array:
    """Fields, each (..., *its shape in shapes), -> (..., total width) in field order."""
    lead = fields[0].shape[:fields[0].ndim - len(shapes[0])]
    for name, x, shape in zip(fields._fields, fields, shapes):
        if x.shape != lead + shape:
            raise ValueError(f"{type(fields).__name__}.{name}: shape {x.shape}, expected "
                             f"{lead + shape}")
    return jnp.concatenate([jnp.reshape(x, lead + (math.prod(shape),))
                            for x, shape in zip(fields, shapes)], axis=-1)


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """Where each block of the observation (..., size) lies; hashable, so it can be static.

    K = num_neighbours, L = num_obstacles_observed, P = 2 * patch_half + 1, R = num_rays.
    """

    num_neighbours: int
    num_obstacles_observed: int
    patch_half: int
    num_rays: int

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"ObsLayout: {field.name} must be an int >= 0, got {value!r}")

    @classmethod
    def from_size(cls, size: int, num_neighbours: int, num_obstacles_observed: int,
                  num_rays: int) -> ObsLayout:
        """The layout of observations of `size` numbers with these slots and rays (the patch
        is what is left over); ValueError if no patch_half fits."""
        patch_cells = size - (cls(num_neighbours, num_obstacles_observed, 0, num_rays).size - 1)
        side = math.isqrt(max(patch_cells, 0))
        if side * side != patch_cells or side % 2 == 0:
            raise ValueError(f"ObsLayout: no coverage patch fits an observation of {size} with "
                             f"K={num_neighbours}, L={num_obstacles_observed}, R={num_rays}")
        return cls(num_neighbours, num_obstacles_observed, (side - 1) // 2, num_rays)

    @property
    def shapes(self) -> ObsBlocks:
        """The trailing shape of each block, e.g. neighbours (K, 7)."""
        side = 2 * self.patch_half + 1
        return ObsBlocks(
            position=(3,), velocity=(3,), target_vector=(3,), target_direction=(3,),
            target_distance=(), time_left=(),
            neighbours=(self.num_neighbours, _width(_NEIGHBOUR_SHAPES)),
            obstacles=(self.num_obstacles_observed, _width(_OBSTACLE_SHAPES)),
            patch=(side * side,), rays=(self.num_rays,))

    def slices(self) -> dict[str, slice]:
        """Block name (an `ObsBlocks` field) -> its slice of the last axis; they tile [0, size)."""
        return _slices(self.shapes)

    @property
    def size(self) -> int:
        return _width(self.shapes)

    def encode(self, blocks: ObsBlocks) -> jax.Array:
        """(..., size) float32 observation from blocks (..., *shape of each block)."""
        return _join(blocks, self.shapes).astype(jnp.float32)

    def decode(self, obs: jax.Array) -> ObsBlocks:
        """Blocks (..., *shape of each) of obs (..., size); numpy in, numpy out."""
        return _split(obs, self.shapes)

    @staticmethod
    def encode_slots(fields: NeighbourSlot | ObstacleSlot) -> jax.Array:
        """(..., 7) neighbour or (..., 6) obstacle slots from their fields (..., *shape)."""
        return _join(fields, _SLOT_SHAPES[type(fields)])

    @staticmethod
    def neighbour_fields(neighbours: jax.Array) -> NeighbourSlot:
        """The fields (..., K, *shape) of the neighbours block (..., K, 7)."""
        return _split(neighbours, _NEIGHBOUR_SHAPES)

    @staticmethod
    def obstacle_fields(obstacles: jax.Array) -> ObstacleSlot:
        """The fields (..., L, *shape) of the obstacles block (..., L, 6)."""
        return _split(obstacles, _OBSTACLE_SHAPES)


class ObsView(NamedTuple):
    """One UAV's observation decoded back to SI units (laid out by `ObsLayout`, described in
    UAVEnv's docstring).

    Shapes for obs (..., obs_size); K neighbour slots, L obstacle slots.
    """

    pos: jax.Array  # (..., 3) m
    vel: jax.Array  # (..., 3) m/s
    to_target: jax.Array  # (..., 3) m
    time_left: jax.Array  # (...,) fraction of the episode left
    nb_rel_pos: jax.Array  # (..., K, 3) m, other UAV minus this one
    nb_rel_vel: jax.Array  # (..., K, 3) m/s
    nb_visible: jax.Array  # (..., K) bool
    ob_to_surface: jax.Array  # (..., L, 2) m, horizontal vector to the nearest surface point
    ob_surface: jax.Array  # (..., L) m, signed horizontal distance to the surface
    ob_above: jax.Array  # (..., L) m, obstacle height minus own altitude
    ob_radius: jax.Array  # (..., L) m
    ob_centre: jax.Array  # (..., L, 2) m, horizontal position of the axis relative to the UAV
    ob_visible: jax.Array  # (..., L) bool
    coverage_patch: jax.Array  # (..., P * P) 1 = covered or outside the arena
    rays: jax.Array  # (..., R) m, free horizontal distance along each range ray


def decode_obs(obs: jax.Array, params: EnvParams, num_neighbours: int,
               num_obstacles_observed: int, num_rays: int) -> ObsView:
    """Split and unscale obs (..., obs_size) into an `ObsView` (the coverage patch is the
    rest of obs_size, so its size need not be given)."""
    layout = ObsLayout.from_size(obs.shape[-1], num_neighbours, num_obstacles_observed, num_rays)
    b = layout.decode(obs)
    nb, ob = layout.neighbour_fields(b.neighbours), layout.obstacle_fields(b.obstacles)
    pos_scale = jnp.stack([params.arena_size / 2, params.arena_size / 2, params.ceiling / 2])
    vel_scale = jnp.stack([params.max_speed_h, params.max_speed_h, params.max_speed_v])
    r = params.sensing_radius
    to_surface, surface = ob.to_surface * r, ob.surface * r
    # to_surface = (unit vector to the axis) * surface: it points away from the axis when the
    # UAV is inside the cylinder's footprint (surface < 0, flying over it).
    to_axis = to_surface / jnp.sqrt(jnp.sum(to_surface ** 2, -1, keepdims=True) + 1e-12) \
        * jnp.where(surface < 0, -1.0, 1.0)[..., None]
    return ObsView(
        pos=(b.position + 1.0) * pos_scale,
        vel=b.velocity * vel_scale,
        to_target=b.target_vector * pos_scale,
        time_left=b.time_left,
        nb_rel_pos=nb.rel_pos * r,
        nb_rel_vel=nb.rel_vel * params.max_speed_h,
        nb_visible=nb.visible > 0.5,
        ob_to_surface=to_surface,
        ob_surface=surface,
        ob_above=ob.above * params.ceiling,
        ob_radius=ob.radius * r,
        ob_centre=to_axis * (surface + ob.radius * r)[..., None],
        ob_visible=ob.visible > 0.5,
        coverage_patch=b.patch,
        rays=b.rays * r,
    )
