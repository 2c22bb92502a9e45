"""The benchmark grid: one dataclass of documented fields (the CLI flags are generated from it) and
the runs it expands to.

Every field of :class:`BenchConfig` is at once a TOML key (``--config grid.toml``) and a CLI flag
(``env_steps`` -> ``--env-steps``), so a grid written down in a file and one typed on the command
line are the same object; precedence is *defaults < TOML < flags*. The defaults are the project's
quick grid (``stagegym bench`` with no arguments), sized to finish in a few minutes on 2 CPU cores.

A TOML grid (keys at the top level or under ``[bench]``)::

    name = "pushball-rl"
    env = ["PushBall", "Tetris"]
    reward = ["sparse", "dense"]
    agent = ["expert", "random", "ppo"]
    seeds = [0, 1, 2, 3, 4]
    env_steps = 50_000
    episodes = 20
    workers = 4

    [agent_kwargs.ppo]          # constructor kwargs, by agent name
    eval_freq = 5000

    [agent_overrides.cem-sim]   # budget / episodes for one agent only
    episodes = 5

    [agent_overrides.bc.extras] # agent-specific budget terms (Budget.extras), e.g. demonstrations
    demos = 10
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: the agents of the quick grid; those whose module does not import are skipped with a note. Its RL agent is
#: ``td3-demos``, the one agent here with any success at the quick budget (PPO, SAC and TD3 from scratch: 0 %
#: after 25 CPU minutes on Push a Ball, benchmarks/rl_pushball); at 4,096 steps its success is mostly that of
#: the behaviour-cloned start it trains from (benchmarks/rl_learned: 42-58 %), so the quick grid shows how a
#: reward steers the first updates, not what it teaches in a full budget
DEFAULT_AGENTS: tuple[str, ...] = ("expert", "random", "cem-sim", "td3-demos")
BACKENDS: tuple[str, ...] = ("local", "ray")
#: keys an ``agent_overrides`` entry may set (they enter the run key, so resume stays exact)
OVERRIDABLE: tuple[str, ...] = ("env_steps", "planner_iterations", "wall_time_s", "episodes", "extras")
#: evaluation episode ``i`` of training seed ``s`` resets with ``EVAL_SEED_BASE + 1000 * s + i``: far
#: from the seeds agents train and collect demonstrations with, so evaluation is on unseen episodes
EVAL_SEED_BASE = 1_000_000
#: the most runs one grid may have: every run trains and evaluates an agent (seconds to hours), so a
#: grid past this is a typo (``--seeds 0-1000000``); split a real one into several grids and files
MAX_RUNS = 10_000


def _help(text: str, *, cli: bool = True) -> dict[str, Any]:
    return {"help": text, "cli": cli}


@dataclass
class BenchConfig:
    """One benchmark grid: env x reward x agent x seed, the budgets, evaluation and execution."""

    name: str = field(
        default="quick",
        metadata=_help(
            "Name of the grid; results and report go to runs/<name>/ unless --out says otherwise. Unset, it is "
            "'quick' for the built-in grid, else made from the envs and agents (e.g. PushBall_ppo+sac)."
        ),
    )
    env: list[str] = field(
        default_factory=lambda: ["stagegym/PushBall-v0"],
        metadata=_help("Env ids (or short names: PushBall, Tetris). Repeat the flag or give a comma list."),
    )
    reward: list[str] = field(
        default_factory=lambda: ["sparse", "dense", "stage-terminal"],
        metadata=_help("Reward plugins (entry points of 'stagegym.rewards'). Repeat or comma list."),
    )
    agent: list[str] = field(
        default_factory=lambda: list(DEFAULT_AGENTS),
        metadata=_help("Agents by entry-point name (see `stagegym bench --list-agents`) or 'module:Class'. Repeat or comma list."),
    )
    skip: list[str] = field(
        # planning on a pixel learned reward scores every candidate frame with the model: ~8 min per episode on 2 cores
        default_factory=lambda: ["cem-sim@stage-terminal"],
        metadata=_help("Agent@reward pairs the grid leaves out (e.g. 'cem-sim@stage-terminal'). Repeat or comma list; '' for none."),
    )
    seeds: list[int] = field(
        default_factory=lambda: [0, 1],
        metadata=_help("Training seeds: values, comma lists or ranges ('0-4' is 0,1,2,3,4)."),
    )
    env_steps: int = field(default=4096, metadata=_help("Budget: environment steps an agent may train for."))
    planner_iterations: int = field(default=2, metadata=_help("Budget: CEM iterations per planning step (planners)."))
    wall_time_s: float = field(default=60.0, metadata=_help("Budget: training stops after this many seconds."))
    vec: str | None = field(
        default=None,
        metadata=_help(
            "SB3 agents' training vector env: 'dummy', 'subproc' or 'batched' (one process, physics on MuJoCo's threads; "
            "runs with the sparse/dense rewards only, learned rewards keep the agent's own). Unset: the agent's own (dummy)."
        ),
    )
    n_envs: int | None = field(default=None, metadata=_help("SB3 agents: training envs stepped together (see --vec). Unset: the agent's own (1)."))
    episodes: int = field(default=10, metadata=_help("Evaluation episodes per run (each on its own unseen seed)."))
    workers: int = field(default=2, metadata=_help("Parallel runs: local processes, or Ray CPUs when starting a local Ray. 0 runs in this process."))
    backend: str = field(default="local", metadata=_help("'local' (process pool) or 'ray' (one remote task per run)."))
    address: str | None = field(default=None, metadata=_help("Ray cluster address (e.g. 'auto' or 'ray://host:10001'); default starts a local Ray."))
    out: Path | None = field(default=None, metadata=_help("Results JSONL (default runs/<name>/results.jsonl)."))
    report_dir: Path | None = field(default=None, metadata=_help("Where the report goes (default: the folder of --out)."))
    resume: bool = field(default=True, metadata=_help("Skip runs already recorded in --out (same env, reward, agent, seed, budget, episodes, kwargs)."))
    overwrite: bool = field(default=False, metadata=_help("Move an existing --out aside (to *.bak) and run the whole grid again."))
    report: bool = field(default=True, metadata=_help("Write the markdown/PNG report and print the table when the grid is done."))
    videos: bool = field(
        default=True,
        metadata=_help("Record one evaluation episode per method and task (the lowest seed's first) as MP4 + GIF with reward and stage curves, for the report."),
    )
    logs: bool = field(default=True, metadata=_help("Give each run a log folder (runs/<name>/logs/<run>) for the agent's own logs."))
    cache_dir: Path = field(
        default=Path("runs/cache"),
        metadata=_help("Where the bench keeps the demonstrations and fitted models of learned rewards, named by content hash (a second run reuses them)."),
    )
    demos: int = field(default=20, metadata=_help("Learned rewards: expert demonstrations to fit on (plus half as many negatives)."))
    heldout: int = field(default=8, metadata=_help("Learned rewards: held-out expert episodes (plus as many negatives) to judge them on."))
    bootstrap_reps: int = field(default=2000, metadata=_help("Bootstrap resamples for the report's confidence intervals."))
    env_kwargs: dict[str, Any] = field(default_factory=dict, metadata=_help("gym.make kwargs for every env (TOML only).", cli=False))
    agent_kwargs: dict[str, dict[str, Any]] = field(
        default_factory=lambda: {"ppo": {"eval_freq": 1000, "eval_episodes": 2}, "td3-demos": {"eval_freq": 1000, "eval_episodes": 2}},
        metadata=_help("Constructor kwargs by agent name (TOML only); tables for dataclass-typed parameters become those dataclasses.", cli=False),
    )
    reward_kwargs: dict[str, dict[str, Any]] = field(
        # the bench fits stage-terminal with the robot's own state (held-out stage accuracy 0.91 vs 0.67 on Push a
        # Ball, benchmarks/reward_quality.md) in a classifier of its own fused with the image's (proprio_head: the
        # bench's own held-out sets, 2026-12-17, 75.3 -> 91.0 % on Tetris, 75.0 -> 87.6 % on Kit Assembly, 92.3 ->
        # 92.4 % on Push a Ball); the paper's visual-only reward: proprio = false, proprio_head = false
        default_factory=lambda: {"stage-terminal": {"fit": {"proprio": True, "proprio_head": True}}},
        metadata=_help(
            "Reward plugin kwargs by reward name (TOML only), e.g. [reward_kwargs.stage-terminal] model_path = ...; a learned "
            "reward without model_path is fitted by the bench, with the config in [reward_kwargs.<name>.fit] (e.g. feature = \"depth\").",
            cli=False,
        ),
    )
    agent_overrides: dict[str, dict[str, Any]] = field(
        default_factory=lambda: {"cem-sim": {"episodes": 2}},
        metadata=_help(f"Per-agent budget/episodes, keys {OVERRIDABLE} (TOML only).", cli=False),
    )

    # ------------------------------------------------------------------ derived paths
    @property
    def out_path(self) -> Path:
        return Path(self.out) if self.out is not None else Path("runs") / self.name / "results.jsonl"

    @property
    def report_path(self) -> Path:
        return Path(self.report_dir) if self.report_dir is not None else self.out_path.parent

    @property
    def log_root(self) -> Path | None:
        return self.out_path.parent / "logs" if self.logs else None

    def to_dict(self) -> dict[str, Any]:
        """JSON/TOML-friendly dict (paths as strings, None dropped for TOML by the caller)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = str(v) if isinstance(v, Path) else v
        return out


# ---------------------------------------------------------------------- loading and merging
def field_names() -> list[str]:
    return [f.name for f in dataclasses.fields(BenchConfig)]


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a grid file; keys may sit at the top level or under ``[bench]``. Unknown keys are an error
    (a typo would otherwise silently fall back to a default)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"grid config {path} does not exist.")
    with path.open("rb") as fh:
        data = tomllib.load(fh)
    if "bench" in data and isinstance(data["bench"], dict):
        rest = {k: v for k, v in data.items() if k != "bench"}
        data = {**rest, **data["bench"]}
    unknown = sorted(set(data) - set(field_names()))
    if unknown:
        raise ValueError(f"{path}: unknown keys {unknown}; known: {field_names()}.")
    return data


def make_config(toml: dict[str, Any] | None = None, **flags: Any) -> BenchConfig:
    """Build a config: dataclass defaults, then ``toml``, then the non-None ``flags``; list values are
    normalised (comma lists split, seed ranges expanded) and everything is validated."""
    values: dict[str, Any] = {}
    for source in (toml or {}, {k: v for k, v in flags.items() if v is not None}):
        unknown = sorted(set(source) - set(field_names()))
        if unknown:
            raise ValueError(f"unknown config fields {unknown}; known: {field_names()}.")
        values.update(source)
    for key in ("env", "reward", "agent", "skip"):
        if key in values:
            values[key] = split_list(values[key])
    if "seeds" in values:
        values["seeds"] = parse_seeds(values["seeds"])
    for key in ("out", "report_dir", "cache_dir"):
        if values.get(key) is not None:
            values[key] = Path(values[key])
    if "name" not in values:
        values["name"] = default_name(values)
    cfg = BenchConfig(**values)
    validate(cfg)
    return cfg


def default_name(values: dict[str, Any]) -> str:
    """'quick' for the built-in grid; else '<envs>_<agents>', so a custom grid does not write into
    runs/quick/, while adding seeds or rewards to a grid keeps its folder (and resumes into it)."""
    defaults = BenchConfig()
    envs, agents = values.get("env", defaults.env), values.get("agent", defaults.agent)
    if list(envs) == defaults.env and list(agents) == defaults.agent:
        return "quick"
    short = "+".join(str(e).split("/")[-1].removesuffix("-v0") for e in envs)
    name = f"{short}_{'+'.join(str(a).replace(':', '.') for a in agents)}"
    if len(name) > 60:
        name = name[:51] + "-" + hashlib.sha1(name.encode()).hexdigest()[:8]
    return name


def split_list(value: Any) -> list[str]:
    """``["a,b", "c"]`` or ``"a,b"`` -> ``["a", "b", "c"]`` (order kept, duplicates dropped)."""
    items = [value] if isinstance(value, str) else list(value)
    out: list[str] = []
    for item in items:
        for part in str(item).split(","):
            part = part.strip()
            if part and part not in out:
                out.append(part)
    return out


def parse_seeds(value: Any) -> list[int]:
    """Seeds from ints, comma lists and inclusive ranges: ``["0-2", "7"]`` -> ``[0, 1, 2, 7]``; more
    than :data:`MAX_RUNS` seeds is an error (checked before a range is expanded)."""
    items = [value] if isinstance(value, (str, int)) else list(value)
    out: dict[int, None] = {}  # ordered and O(1) to test: a list made long ranges quadratic
    for item in items:
        for part in str(item).split(","):
            part = part.strip()
            if not part:
                continue
            try:
                if "-" in part:
                    lo, hi = (int(x) for x in part.split("-", 1))
                    if hi < lo:
                        raise ValueError
                    seeds = range(lo, hi + 1)
                else:
                    seeds = range(int(part), int(part) + 1)
            except ValueError:
                raise ValueError(f"bad seed {part!r}: give non-negative integers, comma lists or ranges like 0-4.") from None
            if len(seeds) + len(out) > MAX_RUNS:
                raise ValueError(f"seeds {part!r} make more than {MAX_RUNS} seeds; a grid runs every one of them (give fewer, e.g. 0-9).")
            out.update(dict.fromkeys(seeds))
    return list(out)


#: the agents ``--vec`` / ``--n-envs`` apply to (stagegym.baselines.sb3), and their vector envs
SB3_AGENTS: tuple[str, ...] = ("ppo", "sac", "td3", "a2c", "ddpg")
VEC_ENVS: tuple[str, ...] = ("dummy", "subproc", "batched")


def validate(cfg: BenchConfig) -> None:
    """Checks that need no imports of agents or envs (those come in :func:`stagegym.bench.run.plan_bench`)."""
    for key in ("env", "reward", "agent", "seeds"):
        if not getattr(cfg, key):
            raise ValueError(f"the grid needs at least one {key} (--{key}).")
    if any(not isinstance(s, int) or isinstance(s, bool) or s < 0 for s in cfg.seeds):
        raise ValueError(f"seeds must be non-negative integers, got {cfg.seeds[:10]}.")
    size = len(cfg.env) * len(cfg.reward) * len(cfg.agent) * len(cfg.seeds)
    if size > MAX_RUNS:
        raise ValueError(
            f"the grid has {len(cfg.env)} env x {len(cfg.reward)} reward x {len(cfg.agent)} agent x {len(cfg.seeds)} seed = {size} runs, "
            f"more than {MAX_RUNS}; split it into smaller grids (each with its own --out)."
        )
    if cfg.vec is not None and cfg.vec not in VEC_ENVS:
        raise ValueError(f"vec {cfg.vec!r} is not one of {VEC_ENVS}.")
    if cfg.n_envs is not None and (not isinstance(cfg.n_envs, int) or cfg.n_envs < 1):
        raise ValueError(f"n_envs={cfg.n_envs!r}: give a positive integer.")
    if cfg.backend not in BACKENDS:
        raise ValueError(f"backend {cfg.backend!r} is not one of {BACKENDS}.")
    if cfg.episodes < 1:
        raise ValueError(f"episodes={cfg.episodes}: evaluate at least one episode.")
    if cfg.workers < 0:
        raise ValueError(f"workers={cfg.workers}: give 0 (in this process) or more.")
    if cfg.env_steps < 0 or cfg.planner_iterations < 0 or cfg.wall_time_s <= 0:
        raise ValueError("budgets must be non-negative (and wall_time_s > 0).")
    for agent, over in cfg.agent_overrides.items():
        bad = sorted(set(over) - set(OVERRIDABLE))
        if bad:
            raise ValueError(f"agent_overrides[{agent!r}] has keys {bad}; allowed: {list(OVERRIDABLE)}.")
        if not isinstance(over.get("extras", {}), dict):
            raise ValueError(f"agent_overrides[{agent!r}].extras must be a table of budget terms (e.g. demos = 10), got {over['extras']!r}.")
    for agent, kw in cfg.agent_kwargs.items():
        if not isinstance(kw, dict):
            raise ValueError(f"agent_kwargs[{agent!r}] must be a table of constructor kwargs, got {kw!r}.")
    for pair in cfg.skip:
        if pair.count("@") != 1 or not all(pair.split("@")):
            raise ValueError(f"skip entries are AGENT@REWARD (e.g. 'cem-sim@stage-terminal'), got {pair!r}.")
    for reward, kw in cfg.reward_kwargs.items():
        if not isinstance(kw, dict):
            raise ValueError(f"reward_kwargs[{reward!r}] must be a table of plugin kwargs, got {kw!r}.")


def resolve_env(name: str) -> str:
    """Full stagegym id from an id or short name; the error lists the known ones."""
    import stagegym

    return stagegym.resolve_env_id(name)


def resolve_reward(name: str) -> str:
    from stagegym.wrappers import available_rewards

    known = available_rewards()
    if name not in known:
        raise ValueError(
            f"unknown reward {name!r}; registered: {sorted(known)}. Reward plugins register in the "
            "'stagegym.rewards' entry-point group (reinstall stagegym if a built-in is missing)."
        )
    return name


# ---------------------------------------------------------------------- runs
@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid, everything a worker needs (picklable, so it crosses process/Ray boundaries)."""

    env: str
    reward: str
    agent: str
    seed: int
    env_steps: int
    planner_iterations: int
    wall_time_s: float
    episodes: int
    agent_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)
    env_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)
    reward_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)
    #: agent-specific budget terms (``Budget.extras``)
    budget_extras: dict[str, Any] = field(default_factory=dict, hash=False)
    #: where to write the video of the first evaluation episode (None: no video); not part of the key,
    #: so turning videos on or off never makes a run another run
    video_dir: str | None = field(default=None, hash=False, compare=False)

    @property
    def budget(self) -> dict[str, Any]:
        """The run's budget as recorded (``extras`` only when set, so runs without them keep their keys)."""
        out: dict[str, Any] = {"env_steps": self.env_steps, "planner_iterations": self.planner_iterations, "wall_time_s": float(self.wall_time_s)}
        if self.budget_extras:
            out["extras"] = dict(self.budget_extras)
        return out

    def key_dict(self) -> dict[str, Any]:
        """What makes two runs the same run. The agent/env kwargs are in too: a run with other
        constructor arguments is another experiment, and resume must not skip it."""
        return {
            "env": self.env,
            "reward": self.reward,
            "agent": self.agent,
            "seed": int(self.seed),
            "budget": self.budget,
            "episodes": int(self.episodes),
            "agent_kwargs": self.agent_kwargs,
            "env_kwargs": self.env_kwargs,
            **({"reward_kwargs": self.reward_kwargs} if self.reward_kwargs else {}),
        }

    @property
    def key(self) -> str:
        return run_key(self.key_dict())

    @property
    def run_id(self) -> str:
        """Readable, unique folder name for the run's logs."""
        short = self.env.split("/")[-1].removesuffix("-v0")
        return f"{short}-{self.reward}-{self.agent.replace(':', '.')}-s{self.seed}-{hashlib.sha1(self.key.encode()).hexdigest()[:8]}"

    def label(self) -> str:
        return f"{self.env.split('/')[-1]} {self.reward} {self.agent} s{self.seed}"

    def eval_seeds(self) -> list[int]:
        return [EVAL_SEED_BASE + 1000 * int(self.seed) + i for i in range(self.episodes)]


def _reward_kwargs(cfg: BenchConfig, env: str, reward: str, models: dict[tuple[str, str], Path] | None) -> dict[str, Any]:
    out = {k: v for k, v in cfg.reward_kwargs.get(reward, {}).items() if k != "fit"}  # fit: how the bench fits it
    if models and (env, reward) in models:
        out["model_path"] = str(models[(env, reward)])
    return out


def run_key(key_dict: dict[str, Any]) -> str:
    """Canonical JSON of a run's identity (sorted keys, no spaces): the resume key stored in each record."""
    return json.dumps(key_dict, sort_keys=True, separators=(",", ":"), default=str)


def expand(cfg: BenchConfig, *, agents: list[str] | None = None, models: dict[tuple[str, str], Path] | None = None) -> list[RunSpec]:
    """The grid's runs, env x reward x agent x seed, with per-agent overrides and kwargs applied;
    ``models`` gives the fitted model file of a learned reward per (env, reward) (its ``model_path``)."""
    specs = []
    for env in cfg.env:
        for reward in cfg.reward:
            for agent in agents if agents is not None else cfg.agent:
                if f"{agent}@{reward}" in cfg.skip:
                    continue
                over = cfg.agent_overrides.get(agent, {})
                kwargs = dict(cfg.agent_kwargs.get(agent, {}))
                if agent in SB3_AGENTS:
                    if cfg.vec is not None and (cfg.vec != "batched" or reward in ("sparse", "dense")):
                        kwargs["vec_env"] = cfg.vec
                    if cfg.n_envs is not None:
                        kwargs["n_envs"] = cfg.n_envs
                for seed in cfg.seeds:
                    specs.append(
                        RunSpec(
                            env=env,
                            reward=reward,
                            agent=agent,
                            seed=int(seed),
                            env_steps=int(over.get("env_steps", cfg.env_steps)),
                            planner_iterations=int(over.get("planner_iterations", cfg.planner_iterations)),
                            wall_time_s=float(over.get("wall_time_s", cfg.wall_time_s)),
                            episodes=int(over.get("episodes", cfg.episodes)),
                            agent_kwargs=dict(kwargs),
                            env_kwargs=dict(cfg.env_kwargs),
                            reward_kwargs=_reward_kwargs(cfg, env, reward, models),
                            budget_extras=dict(over.get("extras", {})),
                        )
                    )
    return specs
