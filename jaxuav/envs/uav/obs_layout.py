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
    missing: jax.Array  # (..., 1) 1 = this slot's return was dropped (then all else is 0);
    #   (..., 0) unless the layout has sensor_faults


class ObstacleSlot(NamedTuple):
    """The fields of obstacle slots with leading shape (...) (typically (N, L))."""

    to_surface: jax.Array  # (..., 2) horizontal vector to the nearest surface / sensing radius
    surface: jax.Array  # (...,) signed horizontal distance to the surface / sensing radius
    above: jax.Array  # (...,) obstacle height minus own altitude / ceiling
    radius: jax.Array  # (...,) obstacle radius / sensing radius
    visible: jax.Array  # (...,) 1 = surface within the sensing radius, 0 = empty
    velocity: jax.Array  # (..., 2) the obstacle's horizontal velocity / v_h (0 for a building);
    #   (..., 0) unless the layout has obstacle_velocity (worlds with intruders)
    missing: jax.Array  # (..., 1) 1 = dropped, as for neighbours; (..., 0) without sensor_faults


class ObsBlocks(NamedTuple):
    """One UAV's observation split into its blocks, in order; leading shape (...)."""

    position: jax.Array  # (..., 3) x / (S/2) - 1, y / (S/2) - 1, z / (H/2) - 1
    velocity: jax.Array  # (..., 3) vx / v_h, vy / v_h, vz / v_v
    target_vector: jax.Array  # (..., 3) own target minus position, scaled like the position
    target_direction: jax.Array  # (..., 3) unit vector to own target
    target_distance: jax.Array  # (...,) distance to own target / S
    time_left: jax.Array  # (...,) 1 - t / max_steps
    neighbours: jax.Array  # (..., K, k) `NeighbourSlot` fields per slot, nearest first
    obstacles: jax.Array  # (..., L, l) `ObstacleSlot` fields per slot, nearest first
    patch: jax.Array  # (..., P * P) team coverage map around the UAV, 1 = covered
    rays: jax.Array  # (..., R) free horizontal distance / sensing radius per range ray
    ray_missing: jax.Array  # (..., R) 1 = that ray's return was dropped (the ray then reads 0);
    #   (..., 0) unless the layout has sensor_faults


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


# How each block and slot field is scaled, for `ObsLayout.describe` (S arena_size, H ceiling,
# v_h max_speed_h, v_v max_speed_v, r sensing_radius, T max_steps; the symbols' values in the
# env's params are given beside them). The comments of the NamedTuples above say the same.
SCALES = {
    "position": "x / (S/2) - 1, y / (S/2) - 1, z / (H/2) - 1",
    "velocity": "vx / v_h, vy / v_h, vz / v_v (m/s)",
    "target_vector": "own target minus position, x, y / (S/2), z / (H/2)",
    "target_direction": "unit vector to own target",
    "target_distance": "distance to own target / S",
    "time_left": "1 - t / T",
    "neighbours": "K slots, nearest flying UAV first",
    "obstacles": "L slots, nearest obstacle surface first",
    "patch": "P x P team coverage cells around the UAV, row-major in x, y; 1 = covered",
    "rays": "free horizontal distance / r per range ray, ray k at angle 2 pi k / R from +x",
    "ray_missing": "1 = that ray's return was dropped (it then reads 0)",
    "rel_pos": "other UAV minus this one / r (x, y, z)",
    "rel_vel": "other UAV minus this one / v_h (x, y, z)",
    "visible": "1 = occupied slot, 0 = empty",
    "missing": "1 = this slot's return was dropped (all else 0)",
    "to_surface": "horizontal vector to the nearest surface / r",
    "surface": "signed horizontal distance to the surface / r",
    "above": "obstacle height minus own altitude / H",
    "radius": "obstacle radius / r",
    "obstacle_velocity": "the obstacle's horizontal velocity / v_h (0 for a building)",
}


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """Where each block of the observation (..., size) lies; hashable, so it can be static.

    K = num_neighbours, L = num_obstacles_observed, P = 2 * patch_half + 1, R = num_rays.
    obstacle_velocity adds each obstacle slot's velocity (2 numbers: worlds with intruders);
    sensor_faults (an env that can drop returns) adds a missing flag to every neighbour and
    obstacle slot (1 number each) and one per range ray (the ray_missing block, R numbers), so
    that a dropped return is told apart from an empty slot or a free ray. Both off: the layout
    of the fault-free static world, 14 + 7 K + 6 L + P^2 + R numbers.
    """

    num_neighbours: int
    num_obstacles_observed: int
    patch_half: int
    num_rays: int
    obstacle_velocity: bool = False
    sensor_faults: bool = False

    def __post_init__(self):
        for field in dataclasses.fields(self)[:4]:
            value = getattr(self, field.name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"ObsLayout: {field.name} must be an int >= 0, got {value!r}")
        for field in dataclasses.fields(self)[4:]:
            if not isinstance(getattr(self, field.name), bool):
                raise ValueError(f"ObsLayout: {field.name} must be True or False, got "
                                 f"{getattr(self, field.name)!r}")

    @classmethod
    def from_size(cls, size: int, num_neighbours: int, num_obstacles_observed: int,
                  num_rays: int, obstacle_velocity: bool = False, sensor_faults: bool = False
                  ) -> ObsLayout:
        """The layout of observations of `size` numbers with these slots and rays (the patch
        is what is left over); ValueError if no patch_half fits."""
        flags = dict(obstacle_velocity=obstacle_velocity, sensor_faults=sensor_faults)
        patch_cells = size - (cls(num_neighbours, num_obstacles_observed, 0, num_rays,
                                  **flags).size - 1)
        side = math.isqrt(max(patch_cells, 0))
        if side * side != patch_cells or side % 2 == 0:
            raise ValueError(f"ObsLayout: no coverage patch fits an observation of {size} with "
                             f"K={num_neighbours}, L={num_obstacles_observed}, R={num_rays}")
        return cls(num_neighbours, num_obstacles_observed, (side - 1) // 2, num_rays, **flags)

    @property
    def _flag(self) -> tuple:
        return (1,) if self.sensor_faults else (0,)

    @property
    def neighbour_shapes(self) -> NeighbourSlot:
        """Trailing shape of each field of one neighbour slot."""
        return NeighbourSlot(rel_pos=(3,), rel_vel=(3,), visible=(), missing=self._flag)

    @property
    def obstacle_shapes(self) -> ObstacleSlot:
        """Trailing shape of each field of one obstacle slot."""
        return ObstacleSlot(to_surface=(2,), surface=(), above=(), radius=(), visible=(),
                            velocity=(2,) if self.obstacle_velocity else (0,),
                            missing=self._flag)

    @property
    def shapes(self) -> ObsBlocks:
        """The trailing shape of each block, e.g. neighbours (K, 7)."""
        side = 2 * self.patch_half + 1
        return ObsBlocks(
            position=(3,), velocity=(3,), target_vector=(3,), target_direction=(3,),
            target_distance=(), time_left=(),
            neighbours=(self.num_neighbours, _width(self.neighbour_shapes)),
            obstacles=(self.num_obstacles_observed, _width(self.obstacle_shapes)),
            patch=(side * side,), rays=(self.num_rays,),
            ray_missing=(self.num_rays if self.sensor_faults else 0,))

    def slices(self) -> dict[str, slice]:
        """Block name (an `ObsBlocks` field) -> its slice of the last axis; they tile [0, size)."""
        return _slices(self.shapes)

    @property
    def size(self) -> int:
        return _width(self.shapes)

    def describe(self, params: EnvParams) -> dict:
        """The layout for a reader without jaxuav (e.g. an onboard program fed an exported
        policy): per block its name, offset, shape and scale, per slot field its offset
        within the slot, and the values of the scales' symbols in these params."""
        blocks = [{"name": name, "offset": sl.start, "size": sl.stop - sl.start,
                   "shape": list(shape), "scale": SCALES[name]}
                  for (name, sl), shape in zip(self.slices().items(), self.shapes)
                  if sl.stop > sl.start]
        for block, shapes in (("neighbours", self.neighbour_shapes),
                              ("obstacles", self.obstacle_shapes)):
            fields = [{"name": name, "offset": sl.start, "size": sl.stop - sl.start,
                       "scale": SCALES["obstacle_velocity" if (block, name) == (
                           "obstacles", "velocity") else name]}
                      for name, sl in _slices(shapes).items() if sl.stop > sl.start]
            for b in blocks:
                if b["name"] == block:
                    b["slot_fields"] = fields
        symbols = {"S": params.arena_size, "H": params.ceiling, "v_h": params.max_speed_h,
                   "v_v": params.max_speed_v, "r": params.sensing_radius, "T": params.max_steps}
        return {"size": self.size, "blocks": blocks,
                "symbols": {k: float(v) for k, v in symbols.items()},
                "K": self.num_neighbours, "L": self.num_obstacles_observed,
                "P": 2 * self.patch_half + 1, "R": self.num_rays}

    def encode(self, blocks: ObsBlocks) -> jax.Array:
        """(..., size) float32 observation from blocks (..., *shape of each block)."""
        return _join(blocks, self.shapes).astype(jnp.float32)

    def decode(self, obs: jax.Array) -> ObsBlocks:
        """Blocks (..., *shape of each) of obs (..., size); numpy in, numpy out."""
        return _split(obs, self.shapes)

    def encode_slots(self, fields: NeighbourSlot | ObstacleSlot) -> jax.Array:
        """(..., k) neighbour or (..., l) obstacle slots from their fields (..., *shape)."""
        shapes = (self.neighbour_shapes if isinstance(fields, NeighbourSlot)
                  else self.obstacle_shapes)
        return _join(fields, shapes)

    def neighbour_fields(self, neighbours: jax.Array) -> NeighbourSlot:
        """The fields (..., K, *shape) of the neighbours block (..., K, k)."""
        return _split(neighbours, self.neighbour_shapes)

    def obstacle_fields(self, obstacles: jax.Array) -> ObstacleSlot:
        """The fields (..., L, *shape) of the obstacles block (..., L, l)."""
        return _split(obstacles, self.obstacle_shapes)


class ObsView(NamedTuple):
    """One UAV's observation decoded back to SI units (laid out by `ObsLayout`, described in
    UAVEnv's docstring).

    Shapes for obs (..., obs_size); K neighbour slots, L obstacle slots. The velocity and
    missing fields are zero (False) where the layout does not carry them.
    """

    pos: jax.Array  # (..., 3) m
    vel: jax.Array  # (..., 3) m/s
    to_target: jax.Array  # (..., 3) m
    time_left: jax.Array  # (...,) fraction of the episode left
    nb_rel_pos: jax.Array  # (..., K, 3) m, other UAV minus this one
    nb_rel_vel: jax.Array  # (..., K, 3) m/s
    nb_visible: jax.Array  # (..., K) bool
    nb_missing: jax.Array  # (..., K) bool: the slot's return was dropped
    ob_to_surface: jax.Array  # (..., L, 2) m, horizontal vector to the nearest surface point
    ob_surface: jax.Array  # (..., L) m, signed horizontal distance to the surface
    ob_above: jax.Array  # (..., L) m, obstacle height minus own altitude
    ob_radius: jax.Array  # (..., L) m
    ob_centre: jax.Array  # (..., L, 2) m, horizontal position of the axis relative to the UAV
    ob_vel: jax.Array  # (..., L, 2) m/s, the obstacle's horizontal velocity
    ob_visible: jax.Array  # (..., L) bool
    ob_missing: jax.Array  # (..., L) bool
    coverage_patch: jax.Array  # (..., P * P) 1 = covered or outside the arena
    rays: jax.Array  # (..., R) m, free horizontal distance along each range ray
    ray_missing: jax.Array  # (..., R) bool


def _flag(field: jax.Array, lead: tuple) -> jax.Array:
    """A missing field (..., 1) as bool (...), or all False where the layout has none."""
    return field[..., 0] > 0.5 if field.shape[-1] else jnp.zeros(lead, bool)


def decode_obs(obs: jax.Array, params: EnvParams, layout: ObsLayout) -> ObsView:
    """Split and unscale obs (..., layout.size) into an `ObsView`."""
    if obs.shape[-1] != layout.size:
        raise ValueError(f"decode_obs: observations of {obs.shape[-1]} numbers, the layout has "
                         f"{layout.size}")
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
    ob_vel = (ob.velocity * params.max_speed_h if ob.velocity.shape[-1]
              else jnp.zeros(ob.surface.shape + (2,)))
    return ObsView(
        pos=(b.position + 1.0) * pos_scale,
        vel=b.velocity * vel_scale,
        to_target=b.target_vector * pos_scale,
        time_left=b.time_left,
        nb_rel_pos=nb.rel_pos * r,
        nb_rel_vel=nb.rel_vel * params.max_speed_h,
        nb_visible=nb.visible > 0.5,
        nb_missing=_flag(nb.missing, nb.visible.shape),
        ob_to_surface=to_surface,
        ob_surface=surface,
        ob_above=ob.above * params.ceiling,
        ob_radius=ob.radius * r,
        ob_centre=to_axis * (surface + ob.radius * r)[..., None],
        ob_vel=ob_vel,
        ob_visible=ob.visible > 0.5,
        ob_missing=_flag(ob.missing, ob.visible.shape),
        coverage_patch=b.patch,
        rays=b.rays * r,
        ray_missing=(b.ray_missing > 0.5 if b.ray_missing.shape[-1]
                     else jnp.zeros(b.rays.shape, bool)),
    )
