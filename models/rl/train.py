"""Train a shared navigation policy with TD3, with or without the CBF filter in the loop.

The paper's Algorithm 1 and the learned rows of its Table I::

    python -m models.rl.train --method rl_cbf_joint --scenario train_4 --seed 0 --episodes 200

Methods (``--method``):

* ``rl``: no filter; reward ``r_g`` = the env's reward (progress, arrival, collision penalty,
  proximity penalty; :class:`envs.reward.RewardConfig`).
* ``rl_cbf_refine``: every action passes the filter at training (and evaluation); reward ``r_g``.
* ``rl_cbf_joint``: the filter in the loop and the reward ``r = r_g + r_c`` with ``r_g`` the
  goal terms alone (no collision or proximity penalty, as in the paper) and ``r_c <= 0`` the
  filter's CBF reward of that robot (``FilterResult.r_c``); ``--r-c-weight`` scales ``r_c``,
  ``--joint-proximity-weight`` keeps the env's proximity penalty in ``r_g`` (both options
  together: the shaped reward of ``results/table1_clutter_shaped``, docs/training.md).
* ``fdmca``: the learned baseline after Long et al. (ICRA 2018): no filter, the env's reward
  as ``rl``; the network sees the last 3 raw lidar scans (1-D conv trunk, ``NetConfig.inputs =
  "scan"``, ``frames = 3``, one hidden layer of 128 after the trunk as in that paper).
* ``mnds``: the learned baseline on the last 10 ego-motion-compensated scans as a 2-D image: no
  filter, the env's reward as ``rl``; the costmap trunk over a stack of ``frames = 10`` maps.

Each method fixes some fields of the networks' :class:`NetConfig` (:data:`METHOD_NETS`); a field
left at its ``NetConfig`` default takes the method's value, and one set to another value raises
(:func:`method_net`). The env stacks as many observations as the network takes
(:func:`models.rl.networks.env_options`: ``history = frames``, and for scans the beams and
range).

Every robot of the team acts with the one policy; the transitions of every robot that was
active before the step go into one replay memory: ``(s, a, a*, r, s', done)`` with ``a`` the
nominal (policy) action and ``a*`` the executed one, both normalised to ``[-1, 1]``;
``--critic-action`` picks the one the critic learns on. ``done`` is the robot's own
termination (arrived or collided); a time limit bootstraps.

World model (filtered methods, ``--world-model``): ``quasi_static`` filters with the static
assumption throughout; ``deep`` is Algorithm 1 as written: the static assumption until episode
``deep_from_episode`` (``M``), then the deep world model (:mod:`models.rl.world_learner`),
which learns from every robot step of the run from the first one, from scratch or from the
shipped checkpoint (``--world.init``). The run writes it as ``world_model.pt`` next to
``policy.pt``, and evaluation filters with it.

Steps: uniformly random normalised actions for the first ``random_steps`` steps, then the
policy plus Gaussian noise (``exploration_noise``, multiplied by ``noise_decay`` per episode
after ``noise_decay_after`` episodes); one TD3 update every ``update_every`` env steps once
``random_steps`` have been taken.

Outputs in ``--out`` (default ``runs/<method>/<scenario>/seed<k>``): ``config.json`` (this
config), ``episodes.csv`` (one row per episode: success and collision rates of the team,
steps, mean return, noise, the filter's world model and the mean world-model loss, seconds
spent in env / filter / policy / TD3 updates / world-model updates), TensorBoard
events in ``tb/``, ``policy.pt`` (the actor and its config, the file evaluation loads) and
``checkpoint/`` (everything to resume: networks, optimisers, replay memory, world-model
learner, RNG states, counters; written every ``checkpoint_every`` episodes). A run given an
``--out`` that holds a checkpoint resumes from it and gives the same result as an
uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import time
import typing
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, NoReturn

import numpy as np
import torch
from tqdm import tqdm

from cbfqp import CascadeFilter, FilterConfig, SafetyFilter
from cbfqp.actions import ActionBounds
from cbfqp.presets import LAYERS, build_layer
from cbfqp.specs import (
    Choice,
    Fields,
    Instance,
    Int,
    Interval,
    Optional,
    Real,
    Spec,
    validate_fields,
)
from cbfqp.world_model import WorldModel
from cbfqp.wrappers import SafetyFilterWrapper
from envs import MultiRobotNavGymEnv
from envs.files import atomic_path, check_output_dir, csv_text, write_text_atomic
from models import cli_util
from models.checkpoint import (
    CheckpointError,
    check_checksum,
    check_finite,
    check_header,
    read_torch,
    tree_checksum,
)
from models.rl.networks import (
    Actor,
    NetConfig,
    TwinCritic,
    env_options,
    network_inputs,
    to_tensors,
)
from models.rl.policy import TD3Policy
from models.rl.replay import Field, ReplayBuffer
from models.rl.td3 import TD3, TD3Config, normalise_action, scale_action
from models.rl.world_learner import WorldLearnerConfig, WorldModelLearner
from models.world.data import next_scan_in_frame
from models.world.world_model import DeepWorldModel
from models.world.world_model import save_checkpoint as save_world_model

MethodName = Literal["rl", "rl_cbf_refine", "rl_cbf_joint", "fdmca", "mnds"]
METHODS: tuple[str, ...] = typing.get_args(MethodName)
"""The training methods (the learned rows of Table I, :mod:`models.experiments.table1`)."""
FILTERED = ("rl_cbf_refine", "rl_cbf_joint")
CRITIC_ACTIONS: dict[str, Literal["nominal", "executed"]] = {"rl_cbf_joint": "nominal"}
"""The action the critic learns on by default, per method (absent: ``"executed"``, which is
the nominal one for an unfiltered method). For ``rl_cbf_joint`` the nominal action won the
measured comparison (docs/training.md): ``r_c`` judges the nominal action, and a critic of
the executed one sees the same ``a*`` after differently penalised proposals. ``rl_cbf_refine``
learns far better with the nominal action too (docs/training.md), but its default stays the
executed one, with which the committed Table I runs were trained (``cbfqp table1`` finds them
by their config)."""
METHOD_NETS: dict[str, dict[str, Any]] = {
    "rl": {"inputs": "costmap"},
    "rl_cbf_refine": {"inputs": "costmap"},
    "rl_cbf_joint": {"inputs": "costmap"},
    "fdmca": {"inputs": "scan", "frames": 3, "hidden": (128,)},
    "mnds": {"inputs": "costmap", "frames": 10},
}
"""Method -> the :class:`NetConfig` fields it fixes (the other fields are the user's)."""
STATE_FORMAT = "cbfqp-train-state"
#: 1: the first version with a format, a version and a checksum (older state.pt are refused).
STATE_VERSION = 1
EPISODE_COLUMNS = (
    "episode", "steps", "global_step", "success", "collision", "timeout", "mean_return",
    "mean_r_c", "interventions", "noise", "world_model", "world_loss", "env_s", "filter_s",
    "policy_s", "update_s", "world_s",
)  # fmt: skip
MAX_SEED = 2**32 - 1
"""The largest ``TrainConfig.seed``."""


@dataclass
class TrainConfig:
    method: MethodName = "rl_cbf_joint"
    """rl: no filter; rl_cbf_refine: filter, env reward; rl_cbf_joint: filter, r_g + r_c;
    fdmca: no filter, env reward, 3 raw scans (1-D conv); mnds: no filter, env reward, 10
    stacked costmaps"""
    scenario: str = "train_4"
    """training scenario (built-in name or TOML path; not an evaluation scene)"""
    seed: int = 0
    """seeds the networks, the noise, the replay sampling and the episodes (env seeds)"""
    episodes: int = 200
    """training episodes (a resumed run continues up to this many)"""
    max_episode_steps: int = 400
    """steps per training episode at most (the scenario's time limit is set to this)"""
    random_steps: int = 3_000
    """uniformly random actions for this many env steps (Algorithm 1's E)"""
    exploration_noise: float = 0.2
    """std of the Gaussian noise on the normalised action"""
    noise_decay_after: int = 30
    """episodes at full exploration noise"""
    noise_decay: float = 0.98
    """the noise is multiplied by this per episode after noise_decay_after"""
    batch_size: int = 64
    """transitions per TD3 update"""
    update_every: int = 2
    """env steps per TD3 update (1: one update per step)"""
    buffer_capacity: int = 400_000
    """robot transitions kept in the replay memory"""
    r_c_weight: float = 1.0
    """rl_cbf_joint: the reward is r_g + r_c_weight * r_c (1: the paper's r = r_g + r_c)"""
    joint_proximity_weight: float = 0.0
    """rl_cbf_joint: the env's proximity penalty kept in r_g with this largest per-step value
    (envs.reward.RewardConfig.proximity_weight; 0: the paper's r_g, the goal terms alone; the
    other methods' env reward has its own 0.2)"""
    critic_action: Literal["nominal", "executed"] | None = None
    """the action the critic learns on: the policy's nominal a (the action r_c judges) or the
    filter's executed a*; None: the method's (CRITIC_ACTIONS: nominal for rl_cbf_joint, whose
    r_c the executed action cannot explain; executed for the others; nominal is the better
    choice for rl_cbf_refine too, docs/training.md)"""
    td3: TD3Config = field(default_factory=TD3Config)
    """TD3 hyper-parameters"""
    net: NetConfig = field(default_factory=NetConfig)
    """actor / critic shapes; the fields the method fixes (METHOD_NETS) follow the method when
    left at their defaults, and raise when set to something else"""
    layer: Literal["cascade", "single", "lean"] = "single"
    """the filtered methods' safety layer: single = one SafetyFilter with the filter config
    below (the crowd-safe defaults; the committed Table I runs), cascade = the paper's
    formulation with the crowd-safe backstop (what goal+cbf evaluates), lean = the
    least-intervening cascade (cbfqp.presets.lean, the cbf-lean layer)"""
    filter: FilterConfig = field(default_factory=FilterConfig)
    """the config of the single-stage layer"""
    world_model: Literal["quasi_static", "deep"] = "quasi_static"
    """the filtered methods' world model: quasi_static = the static assumption throughout
    (Algorithm 1 with M = infinity); deep = Algorithm 1 as written: the static assumption for
    the first deep_from_episode episodes, then the deep world model learned alongside the
    policy from every robot step (models.rl.world_learner)"""
    deep_from_episode: int = 100
    """Algorithm 1's M: the first episode filtered with the deep world model"""
    world_update_every: int = 4
    """env steps per world-model update (world_model = deep; from the first step on)"""
    world: WorldLearnerConfig = field(default_factory=WorldLearnerConfig)
    """how the deep world model learns (world_model = deep)"""
    checkpoint_every: int = 10
    """episodes between checkpoints (and at the end)"""
    out: Path | None = None
    """run directory (default runs/<method>/<scenario stem>/seed<seed>)"""
    threads: int = 2
    """torch CPU threads"""
    progress: bool = True
    """show a progress bar"""

    def __post_init__(self) -> None:
        """Check every field, resolve the method's networks (:func:`method_net`) and the
        critic's action.

        Raises:
            ValueError: a field out of range (``_TRAIN_SPECS``, :mod:`cbfqp.specs`: the
                message names it, ``TrainConfig.<field> must be ..., got ...``): the counts
                must be integers (``episodes``, ``max_episode_steps``, ``batch_size``,
                ``update_every``, ``buffer_capacity``, ``world_update_every``,
                ``checkpoint_every``, ``threads`` and ``world``'s ``capacity``, ``batch_size``
                and ``channels`` >= 1; ``random_steps``, ``noise_decay_after`` and
                ``deep_from_episode`` >= 0), ``seed`` an integer from 0 to :data:`MAX_SEED`,
                the noise, the weights and ``world.lr`` finite and >= 0 (``noise_decay`` <= 1,
                ``world.lr`` > 0), ``world.init`` ``"scratch"`` or ``"shipped"``, the
                choices (``layer``, ``world_model``, ``critic_action``) among theirs; or a
                combination that does not apply (``joint_proximity_weight`` or
                ``world_model = "deep"`` with a method
                they do not apply to, a network field the method fixes).
        """
        validate_fields(self, _TRAIN_SPECS)
        if self.joint_proximity_weight and self.method != "rl_cbf_joint":
            raise ValueError(
                f"joint_proximity_weight applies to rl_cbf_joint only (method {self.method!r} "
                f"keeps the env's reward as it is)"
            )
        self.net = method_net(self.method, self.net)
        if self.critic_action is None:
            self.critic_action = CRITIC_ACTIONS.get(self.method, "executed")
        if self.world_model == "deep" and self.method not in FILTERED:
            raise ValueError(
                f"world_model 'deep' is the filter's world model; method {self.method!r} runs "
                f"unfiltered (filtered methods: {', '.join(FILTERED)})"
            )


def _count(least: int) -> Int:
    return Int(Interval(least))


_TRAIN_SPECS: Mapping[str, Spec] = {
    "method": Choice(),  # which one: method_net (``unknown method ...``)
    "scenario": Choice(),
    "seed": Int(Interval(0, MAX_SEED)),
    "episodes": _count(1),
    "max_episode_steps": _count(1),
    "random_steps": _count(0),
    "exploration_noise": Real(Interval(0.0)),
    "noise_decay_after": _count(0),
    "noise_decay": Real(Interval(0.0, 1.0)),
    "batch_size": _count(1),
    "update_every": _count(1),
    "buffer_capacity": _count(1),
    "r_c_weight": Real(Interval(0.0)),
    "joint_proximity_weight": Real(Interval(0.0)),
    "critic_action": Optional(Choice(("nominal", "executed"))),
    "td3": Instance(TD3Config),
    "net": Instance(NetConfig),
    "layer": Choice(("cascade", "single", "lean")),
    "filter": Instance(FilterConfig),
    "world_model": Choice(("quasi_static", "deep")),
    "deep_from_episode": _count(0),
    "world_update_every": _count(1),
    "world": Fields(
        WorldLearnerConfig,
        {
            "init": Choice(("scratch", "shipped")),
            "capacity": _count(1),
            "batch_size": _count(1),
            "lr": Real(Interval(0.0, low_open=True)),
            "channels": _count(1),
        },
    ),
    "checkpoint_every": _count(1),
    "out": Optional(Instance((str, os.PathLike))),
    "threads": _count(1),
    "progress": Instance(bool),
}
"""The check of each :class:`TrainConfig` field (``world``'s as ``TrainConfig.world.<field>``:
:class:`WorldLearnerConfig` has no checks of its own)."""


def method_net(method: str, net: NetConfig | None = None) -> NetConfig:
    """``net`` (default :class:`NetConfig`) with the fields ``method`` fixes
    (:data:`METHOD_NETS`): a field at its ``NetConfig`` default takes the method's value.

    Raises:
        ValueError: ``method`` is unknown, or ``net`` sets a field the method fixes to another
            value.
    """
    if method not in METHOD_NETS:
        raise ValueError(f"unknown method {method!r}; known methods: {', '.join(METHODS)}")
    net = NetConfig() if net is None else net
    default = NetConfig()
    for name, value in METHOD_NETS[method].items():
        given = getattr(net, name)
        if given != value and given != getattr(default, name):
            raise ValueError(
                f"method {method!r} takes net.{name} = {value!r}, got {given!r} "
                f"(leave --net.{name.replace('_', '-')} out)"
            )
    return dataclasses.replace(net, **METHOD_NETS[method])


def run_dir(config: TrainConfig) -> Path:
    """The run's output directory."""
    if config.out is not None:
        return Path(config.out)
    return Path("runs") / config.method / Path(config.scenario).stem / f"seed{config.seed}"


def make_env(config: TrainConfig) -> Any:
    """The team env of the training scenario (stacking what the network takes), with the
    filter for the filtered methods."""
    reward = None
    if config.method == "rl_cbf_joint":  # r_g: the goal terms (and the optional proximity term)
        reward = {"collision_penalty": 0.0, "proximity_weight": config.joint_proximity_weight}
    env = MultiRobotNavGymEnv(
        config.scenario, time_limit_s=config.max_episode_steps * config.filter.condition.dt,
        reward=reward,
        **env_options(config.net),
    )  # fmt: skip
    if config.method in FILTERED:
        env = SafetyFilterWrapper(env, layer=make_layer(config.layer, config.filter))
    return env


def prepare_env(config: TrainConfig) -> Any:
    """:func:`make_env`, reset once with the first episode's seed: a scenario that is unknown,
    malformed or cannot be laid out fails here, before a run writes anything.

    Raises:
        ValueError: an unknown scenario or a bad scenario file (the message names the field).
        RuntimeError: the reset cannot place the obstacles or the robots (an arena too full).
    """
    env = make_env(config)
    try:
        env.reset(seed=config.seed * 100_000)
    except BaseException:
        env.close()
        raise
    return env


def make_layer(
    kind: str, filter_config: FilterConfig | None = None, world_model: WorldModel | None = None
) -> SafetyFilter | CascadeFilter:
    """The safety layer of a filtered method: :func:`cbfqp.presets.build_layer` of ``kind``
    (``TrainConfig.layer``: ``"single"``, ``"cascade"`` or ``"lean"``) on ``world_model``
    (None: the quasi-static model; a cascade's backstop keeps it, as the evaluated
    ``cbf-deep`` layer does). ``filter_config`` (``TrainConfig.filter``) is the single
    filter's; the cascades do not use it. Raises :class:`cbfqp.exceptions.InputError` (a
    ValueError) for an unknown ``kind``."""
    preset = LAYERS.get(kind)
    takes_config = preset is not None and preset.takes_config
    return build_layer(kind, world_model, filter_config if takes_config else None)


def replay_obs_fields(net: NetConfig) -> dict[str, Field]:
    """The replay memory's observation fields: the network inputs of :func:`network_inputs`.

    Costmaps are binary and bit-packed. Scans are stored as float16: the normalised ranges lie
    in [0, 1], where float16 keeps 11 significant bits (a rounding error under 1 mm at 4 m, far
    below the 0.1 m costmap cell), and a 3 x 360 scan stack takes half the bytes of float32.
    """
    if net.inputs == "scan":
        stack = Field((net.frames, net.beams), dtype="float16")
    else:
        pooled = net.grid // net.pool
        stack = Field((net.frames, pooled, pooled), binary=True)
    return {net.inputs: stack, "goal": Field((2,)), "velocity": Field((2,))}


def save_checkpoint(
    out: Path,
    agent: TD3,
    buffer: ReplayBuffer,
    progress: dict[str, Any],
    world: WorldModelLearner | None = None,
) -> None:
    """Write ``checkpoint/ep<k>/`` (``state.pt``: agent state, progress and world-model learner;
    ``replay.npz``: the replay memory), then point ``latest.json`` at it and drop the older one:
    a kill at any moment leaves one complete checkpoint.

    ``state.pt`` is a ``torch.save`` dict of ``format`` (:data:`STATE_FORMAT`), ``version``
    (:data:`STATE_VERSION`), ``agent``, ``progress``, ``world`` (None without a deep world
    model) and ``checksum``, the SHA-256 of all the others
    (:func:`models.checkpoint.tree_checksum`); the replay memory carries its own
    (:meth:`ReplayBuffer.save`)."""
    root = out / "checkpoint"
    target = root / f"ep{progress['episode']:05d}"
    if target.exists():
        shutil.rmtree(target)
    with atomic_path(target / "state.pt") as tmp:
        blob = {
            "format": STATE_FORMAT, "version": STATE_VERSION, "agent": agent.state_dict(),
            "progress": progress, "world": None if world is None else world.state_dict(),
        }  # fmt: skip
        blob["checksum"] = tree_checksum(blob)
        torch.save(blob, tmp)
    buffer.save(target / "replay.npz")
    write_text_atomic(root / "latest.json", json.dumps({"dir": target.name}) + "\n")
    for old in root.glob("ep*"):
        if old != target:
            shutil.rmtree(old)


def _checked_progress(path: Path, progress: Any) -> dict[str, Any]:
    """The ``progress`` record of a checkpoint after checking its fields (else
    CheckpointError): ``episode`` and ``global_step`` integers >= 0, ``rows`` one mapping of
    :data:`EPISODE_COLUMNS` per episode, ``rng`` a state of numpy's default generator."""
    if not isinstance(progress, dict):
        raise CheckpointError(f"{path}: progress is not a mapping")
    for name in ("episode", "global_step"):
        value = progress.get(name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise CheckpointError(f"{path}: progress.{name} must be an integer >= 0, got {value!r}")
    rows = progress.get("rows")
    if not (isinstance(rows, list) and len(rows) == progress["episode"]) or not all(
        isinstance(row, dict) and tuple(row) == EPISODE_COLUMNS for row in rows
    ):
        raise CheckpointError(
            f"{path}: progress.rows must hold one row of {len(EPISODE_COLUMNS)} columns per "
            f"episode ({progress['episode']})"
        )
    try:
        np.random.default_rng().bit_generator.state = progress.get("rng")
    except (TypeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{path}: progress.rng is not a generator state: {exc}") from None
    return progress


def load_checkpoint(
    out: Path, agent: TD3, world: WorldModelLearner | None = None
) -> tuple[ReplayBuffer, dict[str, Any]] | None:
    """The replay memory and progress of the latest checkpoint (agent and world-model learner
    restored in place), or None when ``out`` has no checkpoint.

    Every file is checked (``torch.load(weights_only=True)``, format, version, checksum,
    fields, finite weights) before anything is restored. A checkpoint written before
    :data:`STATE_VERSION` 1 (no format, no checksum) is refused rather than migrated: the
    message says to delete ``checkpoint/`` and train the run from scratch (a finished run's
    ``policy.pt`` is what evaluation loads; it never needs the checkpoint).

    Raises:
        CheckpointError: (one line naming the file) ``latest.json`` unreadable or naming
            anything but an ``ep<k>`` folder of ``checkpoint/``; ``state.pt`` or
            ``replay.npz`` missing, unreadable, holding a pickled object, of another format or
            version, corrupted (checksum mismatch), with a non-finite weight, a wrong field, or
            state that does not fit ``agent`` (another network or TD3 config) or ``world``
            (a deep-world-model state without a learner, or the reverse).
    """
    latest = out / "checkpoint" / "latest.json"
    if not latest.exists():
        return None
    try:
        name = json.loads(latest.read_text(encoding="utf-8"))["dir"]
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{latest}: not a checkpoint pointer: {exc!r}") from None
    if not (isinstance(name, str) and re.fullmatch(r"ep\d{5,}", name)):
        raise CheckpointError(f"{latest}: 'dir' must name an ep<k> folder, got {name!r}")
    path = out / "checkpoint" / name / "state.pt"
    state = read_torch(path, "training checkpoint")
    if "format" not in state and "agent" in state:
        raise CheckpointError(
            f"{path}: a checkpoint of older code (no format, no checksum), refused: delete "
            f"{out / 'checkpoint'} to train this run from scratch"
        )
    check_header(
        path, state, STATE_FORMAT, STATE_VERSION, f"{STATE_FORMAT!r} checkpoint",
        f"delete {out / 'checkpoint'} to train this run from scratch",
    )  # fmt: skip
    fields = {"format", "version", "agent", "progress", "world", "checksum"}
    if set(state) != fields:
        raise CheckpointError(
            f"{path}: fields {sorted(map(str, state))}, expected {sorted(fields)}"
        )
    body = {k: v for k, v in state.items() if k != "checksum"}
    check_checksum(path, state["checksum"], body, "the agent, progress or world-model state")
    check_finite(path, {"agent": state["agent"], "world": state["world"]})
    progress = _checked_progress(path, state["progress"])
    if (state["world"] is None) != (world is None):
        saved = "no" if state["world"] is None else "a"
        raise CheckpointError(
            f"{path}: holds {saved} deep-world-model learner state, the run's config "
            f"{'has none' if world is None else 'has one'} (world_model)"
        )
    try:
        agent.load_state_dict(state["agent"])
        if world is not None:
            world.load_state_dict(state["world"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: does not fit this run: {_one_line(exc)}") from None
    return ReplayBuffer.load(path.with_name("replay.npz")), progress


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line (torch's state-dict errors span several)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def save_policy(path: Path, agent: TD3, config: TrainConfig, progress: dict[str, Any]) -> None:
    """The actor alone (what evaluation loads, :class:`models.rl.policy.TD3Policy`)."""
    info = {
        "method": config.method,
        "episodes": progress["episode"],
        "config": json.loads(config_json(config)),
    }
    TD3Policy(agent.actor, config.net, info).save(path)


def config_json(config: TrainConfig) -> str:
    """``config`` as the JSON of ``config.json`` and of a policy's ``info["config"]``; ``filter``
    in its flat stored form (:meth:`cbfqp.FilterConfig.to_flat`), as every stored run has it."""
    data = asdict(config)
    data["filter"] = config.filter.to_flat()
    return json.dumps(data, indent=2, default=str) + "\n"


def episodes_csv(rows: list[dict[str, Any]]) -> str:
    return csv_text(rows, EPISODE_COLUMNS)


@dataclass
class _Run:
    """The state of one :func:`train` run, passed through its steps."""

    config: TrainConfig
    out: Path  # the run directory
    env: Any  # the prepared env (prepare_env), its safety layer swapped at deep_from_episode
    agent: TD3
    world: WorldModelLearner | None  # the deep world model's learner (world_model "deep")
    buffer: ReplayBuffer
    rng: np.random.Generator  # exploration: random actions and noise
    progress: dict[str, Any]  # episode, global_step, rows (and rng at checkpoints)
    writer: Any  # tensorboard SummaryWriter of out / "tb"
    bar: Any  # tqdm progress bar over episodes
    obs_fields: dict[str, Field]  # the replay's observation fields
    low: np.ndarray  # [2] action box (m/s, rad/s)
    high: np.ndarray
    deep_filter: bool = False  # the layer filters with the deep world model now


@dataclass
class _Episode:
    """Per-episode accumulators of ``n`` robots (:func:`_run_episode`)."""

    noise: float  # std of the exploration noise (normalised action units)
    active: np.ndarray  # [n] bool: robots neither arrived nor collided yet
    slots: np.ndarray  # [n] replay slots of the robots' current observations
    returns: np.ndarray  # [n] summed reward
    r_c_sum: np.ndarray  # [n] summed CBF reward
    interventions: int = 0  # filter interventions on active robots
    times: dict[str, float] = field(
        default_factory=lambda: dict.fromkeys(
            ("env_s", "filter_s", "policy_s", "update_s", "world_s"), 0.0
        )
    )  # s per phase, summed over steps
    world_losses: list[float] = field(default_factory=list)
    steps: int = 0


def train(config: TrainConfig) -> dict[str, Any]:
    """Run (or resume) one training run; returns the final progress record.

    The env is built and reset (:func:`prepare_env`), the networks and the world-model learner
    are built and a checkpoint in the run directory is read before anything is written there,
    so a run that cannot start leaves no ``config.json`` or ``tb/`` behind.
    """
    run = _start_run(config)
    while run.progress["episode"] < config.episodes:
        row = _run_episode(run)
        _end_episode(run, row)
    run.bar.close()
    run.writer.close()
    return run.progress


def _start_run(config: TrainConfig) -> _Run:
    """Seed torch, build the env, agent and world-model learner, resume from the run
    directory's checkpoint when there is one (else a fresh buffer and rng), then write
    ``config.json`` and open the tensorboard writer and the progress bar."""
    torch.set_num_threads(config.threads)
    torch.set_flush_denormal(True)  # denormal Adam moments slow every op ~100x on this CPU
    torch.manual_seed(config.seed)
    out = run_dir(config)
    env = prepare_env(config)
    bounds = ActionBounds()
    agent = TD3(Actor(config.net), TwinCritic(config.net), config.td3, seed=config.seed)
    obs_fields = replay_obs_fields(config.net)
    transition_fields = {
        "nominal": Field((2,)), "executed": Field((2,)), "reward": Field(()), "done": Field(()),
    }  # fmt: skip
    world = None
    if config.world_model == "deep":
        world = WorldModelLearner(config.world, config.net.frames, config.net.grid, config.seed)
    resumed = load_checkpoint(out, agent, world)
    if resumed is None:
        buffer = ReplayBuffer(config.buffer_capacity, obs_fields, transition_fields, config.seed)
        rng = np.random.default_rng(config.seed)
        progress: dict[str, Any] = {"episode": 0, "global_step": 0, "rows": []}
    else:
        buffer, progress = resumed
        rng = np.random.default_rng()
        rng.bit_generator.state = progress["rng"]
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "config.json", config_json(config))
    from torch.utils.tensorboard import SummaryWriter  # heavy import, only for a real run

    writer = SummaryWriter(out / "tb", purge_step=progress["global_step"])  # x axis: env steps
    bar = tqdm(total=config.episodes, initial=progress["episode"], disable=not config.progress,
               desc=f"{config.method} seed {config.seed}")  # fmt: skip
    return _Run(config, out, env, agent, world, buffer, rng, progress, writer, bar, obs_fields,
                bounds.low, bounds.high)  # fmt: skip


def _run_episode(run: _Run) -> dict[str, Any]:
    """One episode of the run (the layer switched to the deep world model from
    ``deep_from_episode`` on): steps until every robot is done, the env ends it or
    ``max_episode_steps``; returns its ``episodes.csv`` row."""
    config, env, episode = run.config, run.env, run.progress["episode"]
    if run.world is not None and not run.deep_filter and episode >= config.deep_from_episode:
        env.layer = make_layer(config.layer, config.filter, DeepWorldModel(run.world.net))
        run.deep_filter = True
    noise = config.exploration_noise * config.noise_decay ** max(
        0, episode - config.noise_decay_after
    )
    obs, info = env.reset(seed=config.seed * 100_000 + episode)
    n = np.asarray(obs["velocity"]).shape[0]
    state = network_inputs(obs, config.net)
    ep = _Episode(noise, np.ones(n, dtype=bool), run.buffer.start(state), np.zeros(n), np.zeros(n))
    while ep.steps < config.max_episode_steps:
        ep.steps += 1
        obs, state, info, finished = _step(run, ep, obs, state)
        if finished:
            break
    arrived, collided = np.asarray(info["arrived"]), np.asarray(info["collided"])
    return {
        "episode": episode, "steps": ep.steps, "global_step": run.progress["global_step"],
        "success": float(arrived.mean()), "collision": float(collided.mean()),
        "timeout": float((~arrived & ~collided).mean()), "mean_return": float(ep.returns.mean()),
        "mean_r_c": float(ep.r_c_sum.mean()), "interventions": ep.interventions, "noise": noise,
        "world_model": "deep" if run.deep_filter else "quasi_static",
        "world_loss": float(np.mean(ep.world_losses)) if ep.world_losses else "",
        **{k: round(v, 4) for k, v in ep.times.items()},
    }  # fmt: skip


def _step(
    run: _Run, ep: _Episode, obs: dict[str, Any], state: dict[str, np.ndarray]
) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, Any], bool]:
    """One env step of every robot: act (random for ``random_steps``, else the actor plus
    noise), step the env, store the active robots' transitions, feed the world-model learner,
    maybe update TD3; returns the next observation, network inputs, info and whether the
    episode ends (accumulators and times on ``ep``)."""
    config, env = run.config, run.env
    n = ep.active.shape[0]
    t0 = time.perf_counter()
    if run.progress["global_step"] < config.random_steps:
        nominal = run.rng.uniform(-1.0, 1.0, (n, 2))
    else:
        nominal = run.agent.act(to_tensors(state))
        nominal = np.clip(nominal + run.rng.normal(0.0, ep.noise, (n, 2)), -1.0, 1.0)
    t1 = time.perf_counter()
    if run.world is not None:
        core = env.unwrapped.core
        poses = core.positions.copy(), core.headings.copy()
    next_obs, _, terminated, truncated, info = env.step(scale_action(nominal, run.low, run.high))
    t2 = time.perf_counter()
    executed, r_c, filter_s = _filter_outputs(run, ep, info, nominal)
    reward = np.asarray(info["robot_reward"], dtype=np.float64)
    if config.method == "rl_cbf_joint":
        reward = reward + config.r_c_weight * r_c
    active = ep.active
    done = (np.asarray(info["arrived"]) | np.asarray(info["collided"])) & active
    next_state = network_inputs(next_obs, config.net)
    ep.slots[active] = run.buffer.add(
        ep.slots[active], {k: v[active] for k, v in next_state.items()},
        nominal=nominal[active], executed=executed[active], reward=reward[active],
        done=done[active].astype(np.float64),
    )  # fmt: skip
    ep.returns += np.where(active, reward, 0.0)
    ep.r_c_sum += np.where(active, r_c, 0.0)
    t3 = time.perf_counter()
    if run.world is not None:
        target = next_scan_in_frame(core, *poses)
        run.world.add(obs["costmap"][active], obs["velocity"][active], target[active])
        if run.progress["global_step"] % config.world_update_every == 0:
            ep.world_losses.append(run.world.update())
    t_world = time.perf_counter()
    active &= ~done
    run.progress["global_step"] += 1
    _maybe_update(run)
    t4 = time.perf_counter()
    times = ep.times
    times["policy_s"] += t1 - t0
    times["env_s"] += t2 - t1 - filter_s
    times["filter_s"] += filter_s
    times["world_s"] += t_world - t3
    times["update_s"] += t4 - t_world
    return next_obs, next_state, info, terminated or truncated or not active.any()


def _filter_outputs(
    run: _Run, ep: _Episode, info: dict[str, Any], nominal: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """The executed action ``[n, 2]`` (normalised), ``r_c [n]`` and the filter's wall time (s)
    of a step: the filter's for the filtered methods (their interventions counted on ``ep``),
    else the nominal action, 0 and 0."""
    if run.config.method not in FILTERED:
        return nominal, np.zeros(nominal.shape[0]), 0.0
    executed = normalise_action(info["cbf_action"], run.low, run.high)
    r_c = np.asarray(info["cbf_r_c"], dtype=np.float64)
    filter_s = float(run.env.last_result.filter_time_s)
    ep.interventions += int(np.asarray(info["cbf_interventions"])[ep.active].sum())
    return executed, r_c, filter_s


def _maybe_update(run: _Run) -> None:
    """One TD3 update on a sampled batch every ``update_every`` env steps after
    ``random_steps`` (its metrics logged every 100 updates)."""
    config, step = run.config, run.progress["global_step"]
    if step <= config.random_steps or step % config.update_every != 0:
        return
    batch = to_tensors(run.buffer.sample(config.batch_size))
    obs_b = {k: batch[f"obs/{k}"] for k in run.obs_fields}
    next_b = {k: batch[f"next_obs/{k}"] for k in run.obs_fields}
    metrics = run.agent.update(obs_b, batch[config.critic_action], batch["reward"], next_b,
                               batch["done"])  # fmt: skip
    if run.agent.updates % 100 == 0:
        for key, value in metrics.items():
            run.writer.add_scalar(f"train/{key}", value, step)


def _end_episode(run: _Run, row: dict[str, Any]) -> None:
    """Record an episode's ``row`` (progress, tensorboard, ``episodes.csv``), and every
    ``checkpoint_every`` episodes and at the last one save the checkpoint, the policy and
    (deep world model) the world model."""
    config, progress, out = run.config, run.progress, run.out
    progress["rows"].append(row)
    for key in ("success", "collision", "mean_return", "mean_r_c", "steps"):
        run.writer.add_scalar(f"episode/{key}", row[key], progress["global_step"])
    progress["episode"] = row["episode"] + 1
    write_text_atomic(out / "episodes.csv", episodes_csv(progress["rows"]))
    if progress["episode"] % config.checkpoint_every == 0 or (
        progress["episode"] == config.episodes
    ):
        progress["rng"] = run.rng.bit_generator.state
        save_checkpoint(out, run.agent, run.buffer, progress, run.world)
        save_policy(out / "policy.pt", run.agent, config, progress)
        if run.world is not None:  # the filter's model at evaluation (policy_method)
            meta = {"trained_alongside": config.method, "episodes": progress["episode"]}
            save_world_model(out / "world_model.pt", run.world.net, meta)
    run.bar.update(1)
    run.bar.set_postfix(success=f"{row['success']:.2f}", collision=f"{row['collision']:.2f}")


class _ParsedTrainConfig(TrainConfig):
    # TrainConfig as tyro parses it, not yet checked: tyro shows a ValueError raised while it
    # builds the config as a box of several lines, so main() checks it by building the
    # TrainConfig itself and prints one line. (A comment, not a docstring: tyro would show it.)
    def __post_init__(self) -> None:
        pass


def main(argv: list[str] | None = None, prog: str | None = None) -> None:
    """``python -m models.rl.train`` / ``cbfqp train``: parse the typed config, train, and print
    one JSON line with the success and collision rates of the last 10 episodes.

    Bad input exits with status 2 and one line on stderr before anything is written: a field
    out of range (:meth:`TrainConfig.__post_init__`; the line names ``TrainConfig.<field>``),
    a run directory (``--out``) that cannot be written, a training scenario that is unknown,
    malformed or cannot be laid out (:func:`prepare_env`), or a checkpoint in the run
    directory that does not load (``CheckpointError``). tyro's own errors (an unknown
    option, a value of the wrong type, a nested config's check) are one line with status 2
    too (:func:`models.cli_util.parse`).
    """
    name = prog or "python -m models.rl.train"

    def fail(message: object) -> NoReturn:
        cli_util.fail(name, message)

    parsed = cli_util.parse(_ParsedTrainConfig, argv, name)
    try:
        config = TrainConfig(
            **{f.name: getattr(parsed, f.name) for f in dataclasses.fields(TrainConfig)}
        )
    except ValueError as exc:
        fail(exc)
    out = run_dir(config)
    try:
        check_output_dir(out)
    except ValueError as exc:
        fail(f"run directory {out}: {exc}")
    try:
        prepare_env(config).close()
    except (OSError, ValueError, RuntimeError) as exc:
        fail(f"--scenario {config.scenario}: {exc}")
    try:
        progress = train(config)
    except CheckpointError as exc:  # a file train() reads before it writes anything
        fail(exc)
    last = progress["rows"][-10:]
    summary = {k: float(np.mean([r[k] for r in last])) for k in ("success", "collision")}
    print(json.dumps({"episodes": progress["episode"], "last_10": summary}))


if __name__ == "__main__":
    main()
