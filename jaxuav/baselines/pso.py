"""A particle-swarm receding-horizon planner for `UAVEnv`: the classical optimisation baseline.

Every `replan_every` steps the planner searches the controls of ALL N UAVs over the next `horizon`
steps for the plan with the highest team return, and executes the first `replan_every` actions
of the best plan found (model-predictive control with particle swarm optimisation as the solver).

It is a strong, privileged baseline: it reads the true env state (positions and velocities of
every UAV, every obstacle, the coverage map), not the UAVs' local observations, and its model is
the env itself: the objective of a plan is computed by rolling the env's own pure
`env.step(key, state, action, params)` forward. In calm air (wind_std = 0) the model is exact.
What it cannot know are future wind gusts. By default it plans for the mean wind (the model's
wind_std is 0: certainty equivalence) and, in the model only, grows uav_radius by
gust_margin * wind_std m, so that plans keep clear of the obstacles gusts could push a UAV into
(constraint tightening). With sample_gusts=True it instead draws one gust sequence per planning
call (one model key) and scores every particle, in every iteration, under that same sequence
(common random numbers: particles are compared on the plan alone, not on the luck of their
gusts). Measured on UAV-windy-v0 (256 episodes), that crashed more (6.8% of UAVs; 5.5% with a
2 m margin) than the mean wind (5.4%; 2.3% with the default 3 m margin): a plan tuned to one
gust sample relies on that sample's luck.
Intruders (UAV-dynamic-v0) are in the state it plans on, with their velocities, and the model
moves them as the env does, so it predicts their paths exactly; it is not subject to sensor
faults or delay (UAV-noisy-v0), which act on the UAVs' observations only, and so it is an
upper reference there rather than a peer.

Objective, for one plan a_{0..H-1} (each (N, 3) in [-1, 1]) from the current state s_0:
    J = sum_{t < H} discount^t * live_t * reward_t,
reward_t = env.step(...)[2][0], the weighted team reward alpha r_time + beta r_safety +
gamma r_coverage with params.reward_weights, i.e. exactly what the learner maximises;
live_t = the episode had not ended (terminated or truncated) before step t, so rewards after the
end count 0 (UAVs that arrived or crashed are frozen by the env and earn nothing anyway).
discount = 0.99 by default, the learner's gamma (at the default swarm, 0.98, 0.99 and 1 flew
alike); the env's progress reward pays for heading toward the targets beyond the horizon.

Decision variables: `knots` piecewise-constant controls per UAV, each held for horizon / knots
steps, so D = knots * N * 3 numbers in [-1, 1] (fewer dimensions than one control per step:
the swarm converges in few iterations). Warm start: the previous best plan shifted by
replan_every steps (the last control is held to fill the end) seeds particle 0, and noisy copies
of it and uniform random plans fill the rest; the best plan therefore never scores worse than
the shifted previous one under the call's model key.

Solver: evosax's PSO (Kennedy & Eberhart, 1995), ask/tell inside a `lax.scan` over iterations:
    v <- w v + c1 r1 (personal best - x) + c2 r2 (global best - x),   x <- x + v,
r1, r2 ~ U(0, 1) per particle (evosax draws one pair per particle, not per dimension). Around it
the planner clamps |v| <= max_velocity and clips x to [-1, 1] (evosax's PSO is unconstrained).
The fitness of all particles is one vmap of a lax.scan of env.step over the horizon.

Cost per planning call: num_particles * (iterations + 1) * horizon env steps.

Re-planning schedule: the policy re-plans when its call counter (`PSOCarry.clock`, never reset)
is a multiple of replan_every. In `rollout_stats` every episode in the batch starts at clock 0,
so it re-plans at its steps 0, k, 2k, ...; all episodes re-plan at the same calls, and a custom
batching rule turns the per-episode `lax.cond` into one `cond(any(due))` over the batch instead
of vmap's default select, which would run the optimiser at every step. An episode that starts
between two re-planning calls (only the unrecorded later episodes of rollout_stats' auto-reset)
holds zero acceleration until the next one.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax.tree_util import Partial

from jaxuav.envs.uav.types import EnvParams, EnvState
from jaxuav.program_store import named


TUNED_UAVS = 4  # the team size PSOConfig's defaults were tuned at


@dataclass(frozen=True)
class PSOConfig:
    """Constants of the planner; frozen and hashable (a static argument: changing one
    recompiles). Control units are the env's actions: [-1, 1] per axis, times max_accel.

    The defaults were chosen by measurement on UAV-v0 (4 UAVs, 512 episodes, one
    evaluation key; a different key checks them): 24 particles x 4 iterations over 2 knots
    of a 16-step horizon, re-planned every 4 steps, costs 24 * 5 * 16 / 4 = 480 model steps per
    env step. More particles or iterations cost proportionally more for little gain; longer
    horizons (24 steps) fly longer, coverage-seeking episodes with more crashes; re-planning
    every 8 steps crashes more; fewer random particles (random_fraction 0) crash far more
    (ground crashes: the swarm collapses around the warm start).
    """

    num_particles: int = 24  # swarm size P
    iterations: int = 4  # PSO updates per planning call (after scoring the initial swarm)
    horizon: int = 16  # H, env steps looked ahead (x dt = 0.5 s: 8 s)
    knots: int = 2  # K piecewise-constant controls per UAV over the horizon (H % K == 0)
    replan_every: int = 4  # k, env steps executed from each plan (1 <= k <= H)
    discount: float = 0.99  # per-step discount of the objective (the learner's gamma)
    inertia: float = 0.7  # w, fraction of the velocity kept per iteration
    cognitive: float = 1.5  # c1, pull toward the particle's own best
    social: float = 1.5  # c2, pull toward the swarm's best
    max_velocity: float = 0.5  # clamp on |v| per dimension per iteration, in action units
    init_noise: float = 0.5  # std of the Gaussian noise around the warm start, action units
    random_fraction: float = 0.5  # share of the initial swarm drawn uniformly in [-1, 1]
    sample_gusts: bool = False  # model gusts: False, none (the mean wind); True, one sampled
    #                             sequence per planning call, the same for every particle
    gust_margin: float = 3.0  # m added to uav_radius in the model per m/s^2 of wind_std

    def __post_init__(self):
        problems = []
        for name in ("num_particles", "iterations", "horizon", "knots", "replan_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                problems.append(f"{name} must be an int >= 1, got {value!r}")
        if not problems:
            if self.num_particles < 2:
                problems.append("num_particles must be >= 2")
            if self.horizon % self.knots:
                problems.append(f"horizon ({self.horizon}) must be a multiple of knots "
                                f"({self.knots})")
            if self.replan_every > self.horizon:
                problems.append(f"replan_every ({self.replan_every}) must be <= horizon "
                                f"({self.horizon})")
        if not 0.0 <= self.random_fraction <= 1.0:
            problems.append(f"random_fraction must be in [0, 1], got {self.random_fraction}")
        if problems:
            raise ValueError("PSOConfig: " + "; ".join(problems))

    def for_team(self, num_uavs: int) -> "PSOConfig":
        """These settings with the swarm scaled to a team of num_uavs UAVs. A plan has
        num_uavs x knots x 3 dimensions; the defaults were tuned at TUNED_UAVS (24 particles
        for 24 dimensions), and the swarm keeps that many particles per UAV (6 by default), so
        a plan's cost grows in proportion to the team (and each model step's with it);
        iterations, horizon and re-planning stay."""
        return replace(self, num_particles=max(2, round(self.num_particles * num_uavs
                                                         / TUNED_UAVS)))

    @property
    def num_random(self) -> int:
        """Uniform random particles in the initial swarm (particle 0 is always the warm start)."""
        return min(round(self.random_fraction * self.num_particles), self.num_particles - 1)


class PSOCarry(NamedTuple):
    """The planner's state for one env (the policy's carry)."""

    plan: jax.Array  # (K, N, 3) knots of the plan made at the last re-planning call
    clock: jax.Array  # () int32 policy calls so far; re-plan where clock % replan_every == 0


def expand(knots: jax.Array, horizon: int) -> jax.Array:
    """(H, N, 3) per-step controls of a plan of knots (K, N, 3), each held H / K steps."""
    return jnp.repeat(knots, horizon // knots.shape[0], axis=0)


def shift(knots: jax.Array, steps: int, horizon: int) -> jax.Array:
    """The plan (K, N, 3) advanced by `steps` env steps, the last control held to fill the end.

    Exact when steps is a multiple of H / K; otherwise each knot becomes the mean of the controls
    it now spans.
    """
    k = knots.shape[0]
    seq = expand(knots, horizon)
    seq = jnp.concatenate([seq[steps:], jnp.repeat(seq[-1:], steps, axis=0)])
    return seq.reshape(k, horizon // k, *knots.shape[1:]).mean(1)


def plan_return(env, params: EnvParams, state: EnvState, knots: jax.Array, key: jax.Array,
                config: PSOConfig) -> jax.Array:
    """() the planning objective J of knots (K, N, 3) from state (see the module docstring).

    key is the model key: it fixes the gusts of the H steps (split once per step). params: the
    model's (the planner applies config's gust settings to the env's before calling this).
    """
    def step(loop, x):
        state, live, weight = loop
        action, k = x
        _, state, reward, _, info = env.step(k, state, action, params)
        gained = jnp.where(live, weight * reward[0], 0.0)
        live = live & ~(info["terminated"] | info["truncated"])
        return (state, live, weight * config.discount), gained

    # A state whose episode is already over earns nothing (rollout_episode holds its final one).
    live = jnp.any(state.flying) & (state.t < params.max_steps)
    xs = (expand(knots, config.horizon), jax.random.split(key, config.horizon))
    _, gained = jax.lax.scan(step, (state, live, jnp.ones(())), xs)
    return jnp.sum(gained)


@functools.lru_cache(maxsize=32)
def _solver(num_particles: int, num_dims: int):
    """One evosax PSO per swarm shape: its ask/tell are jitted with the instance as a static
    argument, so reusing it reuses their traces. (Imported here: evosax loads all its
    algorithms, half a second that `import jaxuav` need not pay.)"""
    from evosax.algorithms import PSO

    return PSO(population_size=num_particles, solution=jnp.zeros(num_dims))


def _initial_swarm(key: jax.Array, warm: jax.Array, config: PSOConfig) -> jax.Array:
    """(P, D) positions: the warm start (D,), noisy copies of it, then uniform random plans."""
    k_noise, k_uniform = jax.random.split(key)
    p, d = config.num_particles, warm.shape[0]
    noisy = jnp.clip(warm + config.init_noise * jax.random.normal(k_noise, (p, d)), -1.0, 1.0)
    uniform = jax.random.uniform(k_uniform, (p, d), minval=-1.0, maxval=1.0)
    swarm = jnp.where((jnp.arange(p) >= p - config.num_random)[:, None], uniform, noisy)
    return swarm.at[0].set(warm)


def _optimise(env, config: PSOConfig, params: EnvParams, state: EnvState, key: jax.Array,
              warm_start: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The unjitted body of `plan` (used inside compiled rollouts)."""
    shape = warm_start.shape
    solver = _solver(config.num_particles, warm_start.size)
    es_params = solver.default_params.replace(inertia_coeff=config.inertia,
                                              cognitive_coeff=config.cognitive,
                                              social_coeff=config.social)
    k_swarm, k_init, k_model, k_run = jax.random.split(key, 4)
    model = params.replace(uav_radius=params.uav_radius + config.gust_margin * params.wind_std)
    if not config.sample_gusts:
        model = model.replace(wind_std=jnp.zeros_like(params.wind_std))

    def fitness(x):  # (P, D) -> (P,); evosax minimises
        return -jax.vmap(lambda p: plan_return(env, model, state, p.reshape(shape), k_model,
                                               config))(x)

    def iteration(loop, k):
        es_state, x = loop
        k_tell, k_ask = jax.random.split(k)
        es_state, _ = solver.tell(k_tell, x, fitness(x), es_state, es_params)
        _, asked = solver.ask(k_ask, es_state, es_params)
        # Bounded search: clamp the step, clip the position to the action box.
        velocity = jnp.clip(asked.velocity, -config.max_velocity, config.max_velocity)
        x = jnp.clip(es_state.population + velocity, -1.0, 1.0)
        return (asked.replace(velocity=velocity), x), -es_state.best_fitness

    # evosax's init takes the initial swarm with its scores. Seeding it unscored (+inf) and
    # telling it the scores in the first iteration is the same for PSO (every personal best is
    # then replaced), and keeps a single copy of the model in the compiled program.
    x0 = _initial_swarm(k_swarm, warm_start.reshape(-1), config)
    es_state = solver.init(k_init, x0, jnp.full(config.num_particles, jnp.inf), es_params)
    (es_state, _), best = jax.lax.scan(iteration, (es_state, x0),
                                       jax.random.split(k_run, config.iterations + 1))
    return es_state.best_solution.reshape(shape), best


@functools.partial(jax.jit, static_argnames=("env", "config"))
def plan(env, params: EnvParams, state: EnvState, key: jax.Array,
         config: PSOConfig | None = None, warm_start: jax.Array | None = None
         ) -> tuple[jax.Array, jax.Array]:
    """One planning call for one env (jitted; for latency measurements and tests).

    state: the env's EnvState; key: splits into the swarm's and the model's keys; config:
    default PSOConfig(); warm_start (K, N, 3) in [-1, 1]: the plan that seeds particle 0, as
    it is (the policy passes its previous best plan shifted by replan_every; default zeros).
    Returns (best plan (K, N, 3) in [-1, 1], best objective J so far (iterations + 1,): after
    scoring the initial swarm, then after each PSO iteration; non-decreasing).
    """
    config = PSOConfig() if config is None else config
    if warm_start is None:
        warm_start = jnp.zeros((config.knots, env.num_uavs, env.action_size))
    return _optimise(env, config, params, state, key, warm_start)


@functools.lru_cache(maxsize=32)
def _replanner(env, config: PSOConfig) -> Callable:
    """replan(due, params, state, key, current) -> plan (K, N, 3): a fresh plan warm-started
    from current shifted by replan_every where due, current otherwise.

    Under vmap (many episodes) the optimiser runs once for the whole batch when any episode is
    due, instead of at every call (vmap of a cond with a batched predicate runs both branches);
    each episode still gets exactly what it would get alone.
    """
    k, horizon = config.replan_every, config.horizon

    def fresh(params, state, key, current):
        return _optimise(env, config, params, state, key, shift(current, k, horizon))[0]

    @jax.custom_batching.custom_vmap
    def replan(due, params, state, key, current):
        return jax.lax.cond(due, fresh, lambda *args: args[-1], params, state, key, current)

    @replan.def_vmap
    def _batched(axis_size, in_batched, due, params, state, key, current):
        due_b, *args_b = in_batched
        axes = jax.tree.map(lambda b: 0 if b else None, tuple(args_b))

        def broadcast(x, batched):
            return x if batched else jnp.broadcast_to(x, (axis_size, *x.shape))

        due = broadcast(due, due_b)
        kept = broadcast(current, args_b[-1])

        def planned():
            new = jax.vmap(fresh, in_axes=axes)(params, state, key, current)
            return jnp.where(due[:, None, None, None], new, kept)

        return jax.lax.cond(jnp.any(due), planned, lambda: kept), True

    return replan


@functools.lru_cache(maxsize=32)
def _policy(env, config: PSOConfig) -> Callable:
    """One function object per (env shapes, config), so compiled rollouts are reused."""
    replan = _replanner(env, config)

    def policy(params: EnvParams, key: jax.Array, obs: jax.Array, carry: PSOCarry,
               done: jax.Array, state: EnvState) -> tuple[jax.Array, PSOCarry]:
        # A new episode (done is all True on its first observation): forget the old plan.
        start = jnp.all(done) | (state.t == 0)
        current = jnp.where(start, 0.0, carry.plan)
        offset = carry.clock % config.replan_every  # steps of the plan already executed
        new = replan(offset == 0, params, state, key, current)
        action = expand(new, config.horizon)[offset]
        return action, PSOCarry(plan=new, clock=carry.clock + 1)

    return named(policy, f"pso_policy({env!r}, {config!r})")


def pso_policy(env, params: EnvParams, config: PSOConfig | None = None
               ) -> tuple[Partial, PSOCarry]:
    """The planner as (policy_fn, init_carry) for `rollout_stats` / `rollout_episode` with
    `with_state=True`: policy_fn(key, obs, carry, done, state) -> (action (N, 3), carry).

    policy_fn is a `jax.tree_util.Partial` holding params, so other params (same shapes) reuse
    the compiled rollout. obs is ignored: the planner reads the state. config: default
    PSOConfig().
    """
    config = PSOConfig() if config is None else config
    fn = _policy(env, config)
    init = PSOCarry(plan=jnp.zeros((config.knots, env.num_uavs, env.action_size)),
                    clock=jnp.zeros((), jnp.int32))
    return Partial(fn, params), init


def _on_inner(policy_fn, key, obs, carry, done, state):
    return policy_fn(key, obs, carry, done, state.env_state)


def on_inner_state(policy_fn: Partial) -> Partial:
    """The planner's policy_fn for an env wrapped around the UAVEnv (e.g. the safety filter's
    `Shielded`, whose state holds the UAVEnv's as `env_state`): it plans on the inner state."""
    return Partial(_on_inner, policy_fn)
