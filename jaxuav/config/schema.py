"""The configuration's schema: one frozen dataclass per section, and `Config` made of them.

Keys are flat (`lr`, `num_envs`, `shield_braking`, `env.num_uavs`): each belongs to exactly
one section, and `config.lr` reads `config.ppo.lr`. The pieces of the trainer take the section
they need (`config.ppo`, `config.network`), not the whole config. The shield section is
`config.safety` (its mode key is `shield`). The env section holds the env's id, its
constructor's keyword arguments and its params overrides; which keys an env accepts is the
env's to say (`jaxuav.config.env_section`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Literal

from jaxuav import registry


@dataclass(frozen=True)
class RunConfig:
    """What is trained, how many times, and on how much experience."""

    algo: Literal["mappo"] = "mappo"  # the learner (jaxuav.algorithms)
    seed: int = 0
    num_seeds: int = 1  # independent seeds trained in one program
    seed_mode: Literal["auto", "vmap", "map", "sequential"] = "auto"  # auto: sequential on
    #   CPU (host loop over seeds, one compiled single-seed program), vmap on GPU
    # Devices the envs are laid over (one program, data parallel: each device steps and learns
    #   from num_envs / devices envs; gradients are averaged across them inside the update).
    #   auto: every local device. Placement only: a run may resume on another count.
    devices: int | Literal["auto"] = 1
    total_timesteps: int = 2_000_000  # env steps per seed (one env step moves all agents)
    num_envs: int = 16  # rollout threads
    num_steps: int = 200  # rollout length per update (steps per env)


@dataclass(frozen=True)
class NetworkConfig:
    """The actor and critic (paper Fig. 4, Table 1)."""

    critic: Literal["centralised", "local"] = "centralised"
    rnn: Literal["both", "actor", "critic", "none"] = "both"
    cell: Literal["lstm", "gru"] = "lstm"
    fc_size: int = 128
    rnn_size: int = 64  # the recurrent layer's width; with rnn = "none" the middle FC layer's,
    #                     0 for none (FC -> FC -> head, as most feed-forward MAPPO code)
    activation: Literal["relu", "tanh"] = "relu"
    init_log_std: float = -0.5
    frames: int = 1  # frame stacking: actor and critic read their last `frames` inputs
    #   (zeros before an episode's first step); > 1 needs rnn = "none" (memory without a
    #   recurrent layer, the usual baseline for one)
    # How weight-conditioned networks read ω: input: as more input entries; film: also as a
    #   scale and shift of each FC layer's features (`jaxuav.networks.actor_critic.Torso`);
    #   experts: one actor and one critic per objective, each reading ω as input, their
    #   outputs mixed by the fixed gate softmax(ω / expert_temperature) (a mixture of experts
    #   gated by ω, `jaxuav.networks.actor_critic`; about K times the compute for K objectives)
    conditioning: Literal["input", "film", "experts"] = "input"
    expert_temperature: float = 0.1  # small: each ω flies nearly with the expert of its
    #   largest weight (or its side of the split); large: every expert alike
    expert_split: str = ""  # a reward component: two experts instead, gated by that
    #   component's weight, the second taking over above expert_split_at
    #   (sigmoid((ω_r - expert_split_at) / expert_temperature)); "": an expert per objective
    expert_split_at: float = 0.1
    # Regions instead: "safety=0.95,coverage=0.175" gives three experts, the first flying the
    #   ω whose safety weight is at least 0.95, the second of the rest those whose coverage
    #   weight is at least 0.175, the third the rest (`actor_critic.Gate`); "": none
    expert_regions: str = ""

    def regions(self) -> tuple[tuple[str, float], ...]:
        """expert_regions as ((component, least weight), ...); ValueError if malformed."""
        out = []
        for part in filter(None, (p.strip() for p in self.expert_regions.split(","))):
            name, sep, least = part.partition("=")
            if not sep or not name.strip():
                raise ValueError(f"{part!r} is not component=weight")
            out.append((name.strip(), float(least)))
        return tuple(out)


@dataclass(frozen=True)
class PPOConfig:
    """MAPPO's update (paper eqs. 5-6, Table 1)."""

    lr: float = 1e-3
    anneal_lr: bool = True
    update_epochs: int = 4
    num_minibatches: int = 4  # minibatches of whole training sequences (never split in time)
    chunk_length: int = 10  # steps per recurrent training sequence (stored hidden state at
    #   each chunk start, as in MAPPO); 0: the whole rollout
    gamma: float = 0.99  # discount
    gae_lambda: float = 0.95
    clip_eps: float = 0.2  # policy ratio clip (tau in eq. 5)
    value_clip_eps: float = 0.2  # value clip (epsilon in eq. 6)
    ent_coef: float = 0.0  # sigma in eq. 5 (the paper: 0.1, see configs/paper.toml)
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    # joint: one global norm over the actor's and the critic's gradients together; separate:
    # each network's gradient clipped to max_grad_norm on its own, as the MAPPO reference code
    # and JaxMARL's MAPPO do (an optimizer per network), so that a large value-loss gradient
    # does not shrink the policy's step
    grad_clip: Literal["joint", "separate"] = "joint"
    normalize_advantages: bool = True
    # How the steps of a batch weigh in the policy loss. step: each step alike (so an episode
    #   weighs by its length); episode: each episode alike, its steps' advantages multiplied
    #   by 1 / its steps in the rollout (a piece cut by the rollout's end counts as an episode;
    #   pieces shorter than episode_min_steps weigh by their steps), the weights scaled to a
    #   mean of 1 over the batch. Under weight conditioning each episode is one ω, and with
    #   step weighting the ω whose episodes are long (a survey) outweigh those whose episodes
    #   are short (a flight home): episode weighting gives every ω drawn the same share of
    #   the update, as a per-sequence mean does in policy-gradient fine-tuning.
    loss_weighting: Literal["step", "episode"] = "step"
    episode_min_steps: int = 20


@dataclass(frozen=True)
class MORLConfig:
    """Reward weights (paper eqs. 10-13). fixed: train for env.reward_weights only.
    conditioned: every episode draws its own ω (one weight per reward component of the env)
    from weights_distribution; actor and critic read ω, the critic has one value per reward
    component, the advantage is ω·A."""

    weights: Literal["fixed", "conditioned"] = "fixed"
    weights_distribution: Literal["dirichlet", "box"] = "dirichlet"
    weights_concentration: float = 1.0  # Dirichlet concentration; 1.0: uniform on the simplex
    weights_corners: float = 0.0  # dirichlet: share of episodes at a corner of the simplex
    weights_low: tuple[float, ...] = ()  # box: lower bounds, one per reward component
    weights_high: tuple[float, ...] = ()  # box: upper bounds
    value_head: Literal["auto", "scalar", "vector"] = "auto"  # auto: vector when conditioned
    # none: A_ω = ω·A, so an objective with a wider spread of returns weighs more than its
    # ω says; batch: each component's advantage divided by its standard deviation over the
    # update's batch first, so that ω is the objectives' relative importance (needs the
    # vector critic)
    objective_scale: Literal["none", "batch"] = "none"
    # batch: the objective scale and the advantage normalisation are the whole batch's, each
    # step weighing alike; largest_weight: the batch's episodes are grouped by ω's largest
    # weight (time first, safety first, coverage first; a tie goes to the first), each group
    # gets its own scale and normalisation, and each weighs alike in the policy loss, as if
    # each had a batch of its own (per-task normalisation as in multi-task RL, Hessel et al.
    # 2019), so that the ω whose episodes are long do not outweigh the others
    advantage_groups: Literal["batch", "largest_weight"] = "batch"


@dataclass(frozen=True)
class ShieldConfig:
    """The env's safety filter, where one fits it (`EnvSpec.shield`). off: none; eval: the
    trained policy flies through it when evaluated and exported; train: also in every training
    rollout (the filter is then part of the env PPO learns in). The shield_* numbers are the
    UAV world's filter settings (`jaxuav.envs.uav.safety.ShieldParams`)."""

    shield: Literal["off", "eval", "train"] = "eval"
    shield_braking: float = 0.5  # fraction of env.max_accel the filter counts on to brake
    shield_ground_margin: float = 2.0  # m
    shield_ceiling_margin: float = 1.0  # m
    shield_obstacle_margin: float = 1.5  # m beyond obstacle radius + uav_radius
    shield_top_margin: float = 2.0  # m above the top of an obstacle the UAV is over
    shield_top_clearance: float = 2.0  # m
    shield_uav_margin: float = 2.0  # m beyond env.collision_distance
    shield_escape: float = 1.0  # 1/s, speed away per metre inside a margin
    shield_iterations: int = 3  # projection sweeps

    def settings(self) -> dict[str, Any]:
        """The filter's settings without the shield_ prefix, e.g. {"braking": 0.5, ...}."""
        return {f.name[len("shield_"):]: getattr(self, f.name)
                for f in dataclasses.fields(self) if f.name != "shield"}


@dataclass(frozen=True)
class HostConfig:
    """The host loop around the compiled program."""

    updates_per_chunk: int = 25  # updates per compiled call between progress/log/checkpoints
    checkpoint_every: int = 100  # updates between checkpoints (and always at the end)
    keep_checkpoints: int = 3
    debug_checks: bool = False  # check every op for NaN/inf inside the compiled step (slow)
    tensorboard: bool = False  # also write the metrics as TensorBoard scalars (extra: tensorboard)


@dataclass(frozen=True)
class EnvConfig:
    """The env: a registered id (`jaxuav.registry`), constructor keyword arguments that differ
    from the id's, and params values that differ from the id's."""

    id: str = "UAV-v0"
    kwargs: dict = field(default_factory=dict)  # e.g. {"num_uavs": 8}
    params: dict = field(default_factory=dict)  # e.g. {"max_steps": 100}


# Attribute of Config: section class. The order is the order of keys in files.
SECTIONS: dict[str, type] = {"run": RunConfig, "network": NetworkConfig, "ppo": PPOConfig,
                             "morl": MORLConfig, "safety": ShieldConfig, "host": HostConfig}
# Flat key: the section attribute it belongs to.
KEY_SECTION: dict[str, str] = {f.name: name for name, cls in SECTIONS.items()
                               for f in dataclasses.fields(cls)}
# Where a run computes, not what: a resumed run may change them (`--resume RUN devices=N`).
PLACEMENT_KEYS = ("devices",)


@dataclass(frozen=True)
class Config:
    """One training run: its sections. Defaults: the paper's Table 1 where it gives a value
    (see configs/). Build one from flat keys with `Config.of(lr=3e-4, ...)` or the loaders."""

    run: RunConfig = field(default_factory=RunConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    morl: MORLConfig = field(default_factory=MORLConfig)
    safety: ShieldConfig = field(default_factory=ShieldConfig)
    host: HostConfig = field(default_factory=HostConfig)
    env: EnvConfig = field(default_factory=EnvConfig)

    @classmethod
    def of(cls, env: EnvConfig | None = None, **flat: Any) -> "Config":
        """A Config from flat keys, unchecked (the loaders check; see `jaxuav.config.load`)."""
        unknown = sorted(set(flat) - set(KEY_SECTION))
        if unknown:
            raise TypeError(f"Config.of: unknown keys {unknown}")
        sections = {name: section(**{k: v for k, v in flat.items() if KEY_SECTION[k] == name})
                    for name, section in SECTIONS.items()}
        return cls(**sections, env=env or EnvConfig())

    def replace(self, **flat: Any) -> "Config":
        """This config with flat keys changed, unchecked."""
        values = {k: getattr(self, k) for k in KEY_SECTION}
        return Config.of(env=self.env, **{**values, **flat})

    # ------------------------------------------------------------------------- derived sizes
    @property
    def num_updates(self) -> int:
        return self.total_timesteps // (self.num_envs * self.num_steps)

    @property
    def env_steps_per_update(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def sequence_length(self) -> int:
        """Steps per recurrent training sequence (chunk_length, or the whole rollout)."""
        return self.chunk_length or self.num_steps

    @property
    def num_sequences(self) -> int:
        """Training sequences per update: every env's rollout cut into chunks."""
        return self.num_envs * (self.num_steps // max(self.sequence_length, 1))

    @property
    def vector_critic(self) -> bool:
        """One value per reward component (trained on per-component returns)."""
        return self.value_head == "vector" or (self.value_head == "auto"
                                               and self.weights == "conditioned")

    def env_params(self) -> Any:
        """The params of this config's env: the id's, with the env.* overrides."""
        return registry.make_from(self.env)[1]

    def to_dict(self) -> dict:
        """Flat dict of JSON values (tuples as lists) with the env section nested: what
        config.json, checkpoints and experiment cells hold. The env's keyword arguments sit
        beside its id, as `env.<keyword>` keys do in overrides."""
        flat = {k: getattr(self, k) for k in KEY_SECTION}
        env = {"id": self.env.id, **self.env.kwargs, "params": dict(self.env.params)}
        return json.loads(json.dumps({**flat, "env": env}))


def _flat_property(section: str, key: str) -> property:
    return property(lambda self: getattr(getattr(self, section), key),
                    doc=f"`{key}` of the {section} section")


for _key, _section in KEY_SECTION.items():  # config.lr is config.ppo.lr, and so on
    setattr(Config, _key, _flat_property(_section, _key))


class ConfigError(ValueError):
    """Raised with every problem found in a configuration, one per line."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("invalid configuration:\n  - " + "\n  - ".join(problems))
