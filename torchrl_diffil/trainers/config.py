"""The DIFF-IL run configuration: one schema, validated once, before any work.

Hydra composes ``recipes/config/diffil.yaml`` with a ``scenario/<id>.yaml`` (the paper's
per-task hyperparameters, Appendix B.3 tables) and a ``budget/<name>.yaml`` (how long to
run), checks the result against these dataclasses (an unknown or misspelt key, or a value of
the wrong type, fails there, naming the key), and :func:`validate` checks ranges and ids.
Library code never reads this object: :mod:`torchrl_diffil.trainers.imitation` receives it
whole and hands explicit arguments to every builder.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Optional

from ..envs import ALL_SCENARIOS, ENV_SPECS
from ..envs.scenarios import USER_SCENARIO_PATTERN, is_paper_scenario, scenario_envs
from ..transforms.shifts import canonical_shifts
from ..objectives.methods import METHOD_NAMES, METHODS
from .learners import D3ILConfig, DeGAILConfig, DIFFILConfig, GWILConfig, TPILConfig
from .learners.diffil import SCENARIO_SETTING

__all__ = ["ScenarioConfig", "BudgetConfig", "SACConfig", "DIFFILConfig", "DIFFILRunConfig", "ConfigError", "validate",
           "METHOD_NAMES", "config_from_dict", "migrate_config", "MOVED_KEYS",
           "FAMILY_DEFAULTS", "SCENARIO_HYPERPARAMETERS", "METHOD_OPTIONS", "variant_options", "resolve_bf16",
           "DIFFIL_SCENARIO_SETTINGS", "diffil_scenario_default"]


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the key and the valid choices."""


#: the per-scenario hyperparameters of paper Appendix B.3 (shared table + per-task tables)
SCENARIO_HYPERPARAMETERS = ("lambda_disc", "lambda_gen", "model_batch_size", "model_train_num", "rl_train_num",
                            "lambda_recon", "lambda_fcon", "lambda_gp", "alpha", "lambda_label_seq_source",
                            "lambda_label_seq_target", "lambda_label_frame", "model_lr", "gp_scaled_by_disc")

#: what a scenario that leaves a hyperparameter out inherits, by its target's family: the values of
#: the family's reference scenario in the paper's tables (Appendix B.3: cs-to-pend for the pendulum
#: tasks, cheetah-to-walker for the MuJoCo tasks; tests pin them to those scenario files), with
#: the GP inside lambda_disc (docs/stability.md)
FAMILY_DEFAULTS: dict[str, dict[str, Any]] = {
    "pendulum": dict(lambda_disc=50.0, lambda_gen=0.5, model_batch_size=128, model_train_num=100, rl_train_num=1000,
                     lambda_recon=0.5, lambda_fcon=1.0, lambda_gp=10.0, alpha=0.5, lambda_label_seq_source=10.0,
                     lambda_label_seq_target=1e-3, lambda_label_frame=10.0, model_lr=1e-3, gp_scaled_by_disc=True),
    "mujoco": dict(lambda_disc=0.02, lambda_gen=0.05, model_batch_size=64, model_train_num=100, rl_train_num=1000,
                   lambda_recon=1.0, lambda_fcon=1.0, lambda_gp=10.0, alpha=0.5, lambda_label_seq_source=10.0,
                   lambda_label_seq_target=1e-3, lambda_label_frame=10.0, model_lr=1e-3, gp_scaled_by_disc=True),
}
FAMILY_REFERENCE = {"pendulum": "cs-to-pend", "mujoco": "cheetah-to-walker"}

#: DIFF-IL options (``diffil.<key>``) whose default differs by scenario, not in the paper: the value
#: a scenario runs with while the option is left at ``"scenario"``; a scenario not named here runs
#: the paper's (``None``). Evidence: docs/stability.md (pend-to-cs: ``B^TR`` rows weighted 10 in
#: Eq. A.4 kept seed 1 learning; the same weight starved the reward of cs-to-pend and re2-to-re3)
DIFFIL_SCENARIO_SETTINGS: dict[str, dict[str, Any]] = {"pend-to-cs": {"lambda_label_seq_target_random": 10.0}}
_PER_SCENARIO_KEYS = ("lambda_label_seq_target_random",)


def diffil_scenario_default(key: str, scenario_id: str):
    """What ``diffil.<key>`` left at its default runs as on ``scenario_id``."""
    if key not in _PER_SCENARIO_KEYS:
        return getattr(DIFFILConfig(), key)
    return DIFFIL_SCENARIO_SETTINGS.get(scenario_id, {}).get(key)


@dataclass
class ScenarioConfig:
    """Paper Appendix B.3: shared table + the per-task tables (Pendulum / MuJoCo tasks).

    A scenario pairs a source and a target env (``source``/``target``, any registered env id),
    each rendered with optional visual shifts (``source_shifts``/``target_shifts``,
    :mod:`torchrl_diffil.transforms.shifts`). The paper's scenarios keep their ids and give every
    hyperparameter; a user scenario (id ``<source>-to-<target>_<name>``) may leave any of them
    out (``None``): it then inherits :data:`FAMILY_DEFAULTS` of its target's family, and
    ``inherited`` says which keys did, in the run's resolved ``config.yaml``.
    """

    id: str = "cs-to-pend"
    source: str = "cs"
    target: str = "pend"
    source_shifts: list[Any] = field(default_factory=list)
    target_shifts: list[Any] = field(default_factory=list)
    lambda_disc: Optional[float] = None
    lambda_gen: Optional[float] = None
    model_batch_size: Optional[int] = None
    model_train_num: Optional[int] = None
    rl_train_num: Optional[int] = None
    lambda_recon: Optional[float] = None
    lambda_fcon: Optional[float] = None
    lambda_gp: Optional[float] = None
    alpha: Optional[float] = None
    lambda_label_seq_source: Optional[float] = None
    lambda_label_seq_target: Optional[float] = None
    lambda_label_frame: Optional[float] = None
    model_lr: Optional[float] = None
    gp_scaled_by_disc: Optional[bool] = None
    inherited: str = ""  # written when the config is built: the keys taken from the family defaults

    def resolve(self) -> ScenarioConfig:
        """Fills the hyperparameters left out (``None``) from the target family's defaults and
        records which in ``inherited`` (the run config does it when it is built)."""
        missing = [k for k in SCENARIO_HYPERPARAMETERS if getattr(self, k) is None]
        spec = ENV_SPECS.get(self.target)
        if not missing or spec is None:  # an unknown target is reported by validate()
            return self
        for key in missing:
            setattr(self, key, FAMILY_DEFAULTS[spec.family][key])
        self.inherited = (f"{spec.family} family defaults ({FAMILY_REFERENCE[spec.family]} values, paper "
                          f"Appendix B.3): {', '.join(missing)}")
        return self


@dataclass
class BudgetConfig:
    """How long to run and how big the buffers are (the paper: 50K buffers, hundreds of epochs)."""

    name: str = "quick"
    epochs: int = 6
    dataset_size: int = 10_000
    tl_buffer_size: int = 50_000
    tl_init_size: int = 5_000
    env_steps_per_epoch: int = 1_000
    eval_every: int = 1
    eval_episodes: int = 2
    final_eval_every: int = 6
    final_eval_episodes: int = 10
    health_expert_steps: int = 1_000
    #: steps per evaluation episode; 0: the target's whole episode (the paper's evaluation)
    eval_episode_steps: int = 0


@dataclass
class SACConfig:
    """The SAC learner every method trains on its learned reward (the recipe's ``sac.<key>``);
    each default equals :func:`~torchrl_diffil.modules.sac.make_sac_loss`'s (a test holds them)."""

    batch_size: int = 256  # B^TL rows an update
    lr: float = 1e-3  # the paper's shared table ("Optimizer 1e-3"); the study's runs use it (docs/stability.md)
    alpha_init: float = 1.0  # the initial entropy weight (torchrl's default)
    gamma: float = 0.99
    tau: float = 0.005


@dataclass
class DIFFILRunConfig:
    """A whole run: the scenario (env pair, shifts, schedule and the paper's per-scenario DIFF-IL
    values), the budget, the SAC learner, one section per method (``diffil``, ``tpil``, ``degail``,
    ``d3il``, ``gwil``; a run reads only its own method's), and the machine settings."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    method: str = "diffil"
    seed: int = 0
    device: str = "cpu"
    out_dir: str = "runs/diffil"
    data_dir: str | None = None  # None: $TORCHRL_DIFFIL_DATA or ~/.cache/torchrl_diffil/datasets
    logger: str = "csv"  # csv | wandb (offline works: WANDB_MODE=offline) | none
    resume: bool = False
    # with resume=true: continue the run under method or scenario settings other than those it
    # records (a fork of a copied run directory); without it such a resume is refused
    fork: bool = False
    progress: bool = True
    channels_last: bool = True  # CNN memory format: same numbers, faster on CPU
    # bf16 autocast for the CNNs: true | false | auto (true where the device has native bf16
    # kernels: resolve_bf16, at start-up; the run's config.yaml records the choice). auto: the
    # fp32 screen behaved as the bf16 runs (docs/stability.md), and it halves the 64 px epoch
    bf16: Any = "auto"
    threads_model: int = 2
    threads_rl: int = 1
    on_nan: str = "stop"  # stop | skip: a non-finite loss stops the run, or its update is skipped
    # your own envs: register_envs entries or a YAML file of them (the recipe registers them first)
    envs: Any = None
    sac: SACConfig = field(default_factory=SACConfig)
    # each method's own settings (read only when method=<that method>; DIFF-IL's ablations read diffil)
    diffil: DIFFILConfig = field(default_factory=DIFFILConfig)
    tpil: TPILConfig = field(default_factory=TPILConfig)
    degail: DeGAILConfig = field(default_factory=DeGAILConfig)
    d3il: D3ILConfig = field(default_factory=D3ILConfig)
    gwil: GWILConfig = field(default_factory=GWILConfig)

    def __post_init__(self):
        # here, not in ScenarioConfig: hydra builds the schema from a bare ScenarioConfig, which
        # must stay unresolved so that a scenario file's target decides the family
        if isinstance(self.scenario, ScenarioConfig):
            self.scenario.resolve()
            if isinstance(self.diffil, DIFFILConfig):  # a copy: a section shared by two configs stays as given
                resolved = {}
                for key in _PER_SCENARIO_KEYS:
                    value = getattr(self.diffil, key)
                    if value == SCENARIO_SETTING:
                        value = diffil_scenario_default(key, self.scenario.id)
                    # hydra passes `=10` as an int: one spelling, so stored configs group as one setting
                    resolved[key] = float(value) if isinstance(value, int) and not isinstance(value, bool) else value
                self.diffil = replace(self.diffil, **resolved)


#: the run-level options that change what a method learns, as ``section.key`` paths: a run with
#: another value of one is a variant, which reports keep apart from the defaults' runs (machine
#: settings such as threads, bf16, device or the logger are not among them, nor the diagnostics)
METHOD_OPTIONS = tuple([f"sac.{f.name}" for f in fields(SACConfig)]
                       + [f"diffil.{f.name}" for f in fields(DIFFILConfig) if f.name != "health_grad_every"]
                       + [f"d3il.{k}" for k in ("schedule", "networks", "feature_steps", "feature_lr",
                                                "reward_steps_per_epoch")])

#: keys that were top-level before the method sections, and where they live now (a run's stored
#: config from before is read through :func:`migrate_config`)
MOVED_KEYS = {"rl_batch_size": "sac.batch_size", "sac_lr": "sac.lr", "sac_alpha_init": "sac.alpha_init",
              "gamma": "sac.gamma", "tau": "sac.tau",
              **{f.name: f"diffil.{f.name}" for f in fields(DIFFILConfig)}}


#: keys added with a new default to a section older runs stored whole, and the values those runs
#: ran as: ``{section: [(the added key, a key every stored section had, values), ...]}`` (a stored ``d3il``
#: section without ``schedule`` trained jointly on the shared CNNs; a partial section written by
#: hand, without the old key, is not a stored one and keeps today's defaults)
ADDED_KEYS = {"d3il": [("schedule", "reward_target_random_share", {"schedule": "joint", "networks": "shared"})],
              "diffil": [
                  # stored before diffil.freeze_after_epochs' default became 50: they trained to the end
                  ("freeze_after_epochs", "critic_steps_per_generator_step", {"freeze_after_epochs": None}),
                  # stored before the option existed: Eq. A.4 (today's default is the scenario's setting)
                  ("lambda_label_seq_target_random", "critic_steps_per_generator_step",
                   {"lambda_label_seq_target_random": None})]}


def migrate_config(d: dict) -> dict:
    """A stored run config (``config.yaml`` or ``metrics.json["config"]``) in today's shape: the
    keys of :data:`MOVED_KEYS` moved into their sections (a value already in the section wins),
    and a section from before :data:`ADDED_KEYS` given the values it ran as."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items() if k not in MOVED_KEYS}
    for old, new in MOVED_KEYS.items():
        if old in d:
            section, key = new.split(".")
            out.setdefault(section, {}).setdefault(key, d[old])
    for section, entries in ADDED_KEYS.items():
        sec = out.get(section)
        for added, stored, values in entries:
            if isinstance(sec, dict) and stored in sec and added not in sec:
                sec.update(values)
    return out


def variant_options(config: dict, scenario_id: str | None = None) -> dict:
    """Of a run's stored config (``metrics.json["config"]``, either shape), the
    :data:`METHOD_OPTIONS` whose value is not today's default, ``{"section.key": value}``; an
    option the config lacks predates it and ran as its default. A learner's section counts only
    for the runs of methods it trains (``diffil`` for DIFF-IL and its ablations; ``sac`` for all).
    ``scenario_id``: the scenario the run is reported as, whose per-scenario defaults apply
    (:data:`DIFFIL_SCENARIO_SETTINGS`; a view copy reported as a paper scenario's run takes that
    one's); default: the config's own."""
    config, default = migrate_config(config), DIFFILRunConfig()
    scenario = scenario_id or (config.get("scenario") or {}).get("id")
    out = {}
    for path in METHOD_OPTIONS:
        section, key = path.split(".")
        method = METHODS.get(config.get("method", "diffil"))
        if section != "sac" and (method.learner if method else config.get("method")) != section:
            continue  # another learner's section (the DIFF-IL ablations read diffil's)
        today = (diffil_scenario_default(key, scenario) if section == "diffil"
                 else getattr(getattr(default, section), key))
        if key in config.get(section, {}) and config[section][key] != today:
            out[path] = config[section][key]
    return out


def resolve_bf16(value, device: str) -> bool:
    """``bf16=auto`` as the device decides it: on CPU, oneDNN's native bf16 kernels (AVX-512
    BW/VL/DQ, AVX-NE-CONVERT or AMX; emulated bf16 is several times slower than float32,
    docs/measurements.md); on CUDA, ``torch.cuda.is_bf16_supported()``. ``true`` / ``false`` stay."""
    if value != "auto":
        return value
    import torch

    if device.startswith("cuda"):
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    from ..modules.fused import cpu_bf16_supported

    return cpu_bf16_supported()


def _fail(key, value, why):
    raise ConfigError(f"config key {key!r} = {value!r}: {why}")


def validate(cfg: DIFFILRunConfig) -> DIFFILRunConfig:
    """Check ids and ranges; raise :class:`ConfigError` naming the key and the valid choices."""
    s, b = cfg.scenario, cfg.budget
    if not is_paper_scenario(s.id) and not USER_SCENARIO_PATTERN.match(str(s.id)):
        _fail("scenario.id", s.id, f"unknown scenario; valid: {', '.join(ALL_SCENARIOS)}, or a scenario of your "
                                   "own with an id <source>-to-<target>_<name>")
    if (s.source, s.target) != scenario_envs(s.id):
        _fail("scenario.source/target", (s.source, s.target), f"scenario {s.id} is {scenario_envs(s.id)}")
    for key in ("source", "target"):
        if getattr(s, key) not in ENV_SPECS:
            _fail(f"scenario.{key}", getattr(s, key), f"unknown env; valid: {', '.join(ENV_SPECS)} "
                  "(or register your own: torchrl_diffil.envs.register_env, or an `envs:` entry)")
    for key in ("source_shifts", "target_shifts"):
        try:
            canonical_shifts(getattr(s, key))
        except (ValueError, TypeError, KeyError) as err:
            _fail(f"scenario.{key}", getattr(s, key), str(err).strip("'\""))
        if getattr(s, key) and is_paper_scenario(s.id):
            _fail(f"scenario.{key}", getattr(s, key), f"{s.id} is a paper scenario, without shifts: give the "
                  f"shifted pair an id of its own, e.g. {s.id}_shifted")
    missing = [k for k in SCENARIO_HYPERPARAMETERS if getattr(s, k) is None]
    if missing:
        _fail("scenario", s.id, f"no value for {', '.join(missing)}")
    if cfg.method not in METHOD_NAMES:
        _fail("method", cfg.method, f"unknown method; valid: {', '.join(METHOD_NAMES)}")
    for key in _PER_SCENARIO_KEYS:  # resolved when the config was built; left over: built some other way
        if getattr(cfg.diffil, key) == SCENARIO_SETTING:
            _fail(f"diffil.{key}", SCENARIO_SETTING, "not resolved for the scenario: build the run config with "
                  "DIFFILRunConfig(scenario=..., diffil=...) or config_from_dict")
    section = getattr(cfg, METHODS[cfg.method].learner, None)  # the method's own keys
    if section is not None and hasattr(section, "check"):
        try:
            section.check()
        except ValueError as err:
            raise ConfigError(str(err)) from err
    if section is cfg.diffil and cfg.diffil.start_rows_per_buffer >= s.model_batch_size:
        _fail("diffil.start_rows_per_buffer", cfg.diffil.start_rows_per_buffer,
              f"must be below scenario.model_batch_size = {s.model_batch_size} (the rest are drawn uniformly)")
    if not 0.0 < s.alpha < 1.0:
        _fail("scenario.alpha", s.alpha, "must lie in (0, 1)")
    for f in fields(ScenarioConfig):
        v = getattr(s, f.name)
        if f.name.startswith("lambda") and v < 0:
            _fail(f"scenario.{f.name}", v, "must be >= 0")
        if f.name in ("model_batch_size", "model_train_num", "model_lr") and v <= 0:
            _fail(f"scenario.{f.name}", v, "must be > 0")
        if f.name == "rl_train_num" and v < 0:
            _fail("scenario.rl_train_num", v, "must be >= 0")
    for f in fields(BudgetConfig):
        v = getattr(b, f.name)
        if f.name == "name":
            continue
        if f.name == "eval_episode_steps":
            if v < 0:
                _fail("budget.eval_episode_steps", v, "must be >= 0 (0: the target's whole episode)")
        elif f.name in ("tl_init_size", "health_expert_steps"):
            if v < 0:
                _fail(f"budget.{f.name}", v, "must be >= 0 (0: none)")
        elif v <= 0:
            _fail(f"budget.{f.name}", v, "must be positive")
    if b.tl_init_size > b.tl_buffer_size:
        _fail("budget.tl_init_size", b.tl_init_size, f"exceeds budget.tl_buffer_size = {b.tl_buffer_size}")
    for key in ("threads_model", "threads_rl"):
        if getattr(cfg, key) <= 0:
            _fail(key, getattr(cfg, key), "must be positive")
    sac = cfg.sac
    for key in ("batch_size", "lr", "alpha_init"):
        if not getattr(sac, key) > 0:
            _fail(f"sac.{key}", getattr(sac, key), "must be > 0")
    if not 0 < sac.gamma < 1:
        _fail("sac.gamma", sac.gamma, "must lie in (0, 1)")
    if not 0 < sac.tau <= 1:
        _fail("sac.tau", sac.tau, "must lie in (0, 1]")
    if cfg.bf16 not in (True, False, "auto"):
        _fail("bf16", cfg.bf16, "valid: true, false, auto (true where the device has native bf16 kernels)")
    if cfg.logger not in ("csv", "wandb", "none"):
        _fail("logger", cfg.logger, "valid: csv, wandb, none")
    if cfg.on_nan not in ("stop", "skip"):
        _fail("on_nan", cfg.on_nan, "valid: stop, skip")
    if not (cfg.device == "cpu" or cfg.device.startswith("cuda")):
        _fail("device", cfg.device, "valid: cpu, cuda, cuda:<n>")
    return cfg


#: the nested sections of the run config
_SECTIONS = {"scenario": ScenarioConfig, "budget": BudgetConfig, "sac": SACConfig, "diffil": DIFFILConfig,
             "tpil": TPILConfig, "degail": DeGAILConfig, "d3il": D3ILConfig, "gwil": GWILConfig}


def config_from_dict(d: dict) -> DIFFILRunConfig:
    """A run's saved configuration (its ``config.yaml`` or ``metrics.json["config"]``) as a
    :class:`DIFFILRunConfig`. Keys the schema gained since the run was written take their
    defaults; keys that have since moved into a section are read there (:func:`migrate_config`);
    a key the schema does not know is refused by name."""
    def build(cls, values, prefix):
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ConfigError(f"unknown config key(s) {', '.join(prefix + k for k in unknown)}")
        kwargs = {}
        for name, value in values.items():
            if cls is DIFFILRunConfig and name in _SECTIONS:
                value = build(_SECTIONS[name], value, f"{name}.")
            kwargs[name] = value
        return cls(**kwargs)

    return build(DIFFILRunConfig, migrate_config(d), "")
