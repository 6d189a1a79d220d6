"""Glue around a run (config checks, output directory, logger, summary), and how the recipes
report a user's mistake. The run itself is the epoch loop of ``recipes/diffil.py``.

A user's mistake (a bad value, an unknown key, a value of the wrong type, an unknown
scenario or budget) is one line on stderr and exit code 2, with no traceback: our
:class:`~torchrl_diffil.trainers.config.ConfigError`, and hydra's own composition and
validation errors (:func:`user_error_message` turns each into one line). Anything else is a
real fault and keeps its traceback. ``HYDRA_FULL_ERROR=1`` shows the full traceback of both.
"""
from __future__ import annotations

import os
import re
import sys
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from ..objectives.methods import method_label
from .config import MOVED_KEYS, ConfigError, DIFFILRunConfig, validate

__all__ = ["prepare_run_dir", "run_dir_lock", "resumed_setting_changes", "run_summary", "make_logger", "check_writable",
           "user_error_message", "exit_on_user_error", "run_hydra_main", "register_config_envs", "run_config", "USER_ERROR_EXIT_CODE"]

#: the exit code of a user's mistake (as ``argparse`` uses for bad arguments)
USER_ERROR_EXIT_CODE = 2


def register_config_envs(envs) -> list[str]:
    """Register the recipes' ``envs`` config value: a list of
    :func:`~torchrl_diffil.envs.register_envs` entries, a path to a YAML file holding them
    (under ``envs:``), or nothing. A mistake is a :class:`ConfigError` naming ``envs``."""
    from ..envs import EnvRegistrationError, load_envs_file, register_envs

    if not envs:
        return []
    try:
        return register_envs(load_envs_file(envs) if isinstance(envs, str) else envs)
    except (EnvRegistrationError, FileNotFoundError) as err:
        raise ConfigError(f"config key 'envs': {err}") from err


def run_config(values: dict) -> DIFFILRunConfig:
    """The recipe's composed config (a plain dict) as a validated :class:`DIFFILRunConfig`: its
    ``envs`` registered first (a scenario may name them), keys the schema does not know refused
    (hydra lets ``+key=value`` in), every value checked, ``bf16=auto`` decided for this machine
    (:func:`~torchrl_diffil.trainers.config.resolve_bf16`). A mistake is a :class:`ConfigError`."""
    from .config import config_from_dict, resolve_bf16

    register_config_envs(values.get("envs"))
    cfg = config_from_dict(values)
    validate(cfg)
    cfg.bf16 = resolve_bf16(cfg.bf16, cfg.device)
    return cfg


def check_writable(path: Path) -> None:
    """Fail before any work when the output directory cannot be written, naming it."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write_test"
        probe.write_bytes(b"x" * 1024)
        probe.unlink()
    except OSError as err:
        raise ConfigError(f"config key 'out_dir' = {str(path)!r}: output directory {path} is not writable: "
                          f"{err}") from err


def make_logger(kind: str, run_dir: Path, name: str):
    """A torchrl logger: CSV (default, offline), wandb (``WANDB_MODE=offline`` works), or none."""
    if kind == "none":
        return None
    if kind == "csv":
        from torchrl.record.loggers.csv import CSVLogger

        return CSVLogger(exp_name="logs", log_dir=str(run_dir))
    from torchrl.record.loggers.wandb import WandbLogger

    os.environ.setdefault("WANDB_MODE", "offline")
    return WandbLogger(exp_name=name, save_dir=str(run_dir), project="torchrl_diffil")


def check_render_revisions(cfg: DIFFILRunConfig, run_dir: Path, purpose: str = "resume") -> None:
    """A run resumes (or is analysed: ``purpose``) only under the rendering its ``B^TL`` frames
    were made with: a paper env whose rendering changed since (``envs.RENDER_REVISIONS``), or a
    registered env described otherwise than the run recorded (``metrics.json``
    ``env_descriptions``), is a :class:`ConfigError`."""
    import json

    from ..envs import changed_registrations, changed_renderings, render_revision

    metrics = json.loads((run_dir / "metrics.json").read_text()) if (run_dir / "metrics.json").exists() else {}
    envs = (cfg.scenario.source, cfg.scenario.target)
    # runs from before the revisions were recorded saw revision 1 of every env
    for env_id, then in changed_renderings(metrics.get("render_revisions", {}), envs).items():
        raise ConfigError(
            f"{run_dir} was made when env {env_id!r} rendered as revision {then} (now {render_revision(env_id)}: "
            f"see docs/design.md, \"D3IL's renderings\"); its stored frames would mix two views, so it cannot "
            f"{purpose}: start a new run in another out_dir (nothing was changed)")
    # absent in older runs
    for env_id, (then, now) in changed_registrations(metrics.get("env_descriptions") or {}, envs).items():
        raise ConfigError(
            f"{run_dir} was made when env {env_id!r} was registered as {then!r}, now as {now!r}; its stored "
            f"frames would mix two views, so it cannot {purpose}: register it as it was, or start a new run "
            f"in another out_dir (nothing was changed)")


def resumed_setting_changes(cfg: DIFFILRunConfig, stored: dict) -> dict:
    """The settings that decide what a run learns (its method, its scenario's envs and
    hyperparameters, the method options of
    :data:`~torchrl_diffil.trainers.config.METHOD_OPTIONS` its method reads) on which ``cfg``
    differs from the run's stored config (``config.yaml``, read as of today,
    :func:`~torchrl_diffil.trainers.config.migrate_config`): ``{"section.key": (stored, now)}``.
    A key the stored config lacks is not compared."""
    from dataclasses import asdict

    from ..objectives.methods import METHODS
    from .config import METHOD_OPTIONS, SCENARIO_HYPERPARAMETERS, migrate_config

    stored, now = migrate_config(stored), asdict(cfg)
    learner = METHODS[cfg.method].learner
    paths = [f"scenario.{k}" for k in ("source", "target", "source_shifts", "target_shifts", *SCENARIO_HYPERPARAMETERS)]
    paths += [p for p in METHOD_OPTIONS if p.split(".")[0] in ("sac", learner)]
    changes = {"method": (stored["method"], cfg.method)} if stored.get("method", cfg.method) != cfg.method else {}
    for path in paths:
        section, key = path.split(".")
        then = stored.get(section)
        if isinstance(then, dict) and key in then and then[key] != now[section][key]:
            changes[path] = (then[key], now[section][key])
    return changes


@contextmanager
def run_dir_lock(run_dir: Path):
    """Held while a process trains the run in ``run_dir``: a second process on the same directory
    (a command started twice) would interleave two runs' checkpoints and logs, so it is refused
    with :class:`ConfigError` before it builds anything."""
    from ..data.datasets import locked

    def refuse():
        raise ConfigError(f"another process is training the run in {run_dir}: wait for it or stop it "
                          "(nothing was changed)")

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with locked(run_dir / ".run.lock", waiting=refuse):
        yield run_dir


def prepare_run_dir(cfg: DIFFILRunConfig) -> Path:
    """Checks a run's config and output directory before any work, then writes its resolved
    ``config.yaml`` there; returns the directory.

    Raises :class:`ConfigError` (nothing written, no dataset built) for an invalid config, an
    ``out_dir`` that already holds a run (without ``resume=true``) or cannot be written, a run
    made under another rendering of its envs (:func:`check_render_revisions`), a resume under
    other method or scenario settings than the run's ``config.yaml`` records, without ``fork=true``
    (:func:`resumed_setting_changes`), and ``device=cuda`` without CUDA.
    """
    validate(cfg)
    run_dir = Path(cfg.out_dir)
    if (run_dir / "checkpoint.pt").exists() and not cfg.resume:
        raise ConfigError(
            f"{run_dir} already holds a run (checkpoint.pt); pass resume=true to continue it, "
            f"or choose another out_dir: nothing was overwritten"
        )
    if cfg.resume and (run_dir / "checkpoint.pt").exists():
        check_render_revisions(cfg, run_dir)
        stored = run_dir / "config.yaml"
        if stored.exists() and not cfg.fork:
            import yaml

            changes = resumed_setting_changes(cfg, yaml.safe_load(stored.read_text()) or {})
            if changes:
                keep = " ".join(f"{k}={'null' if v is None else v}" for k, (v, _) in changes.items())
                raise ConfigError(
                    f"{run_dir} was made with other settings than this command's "
                    f"({', '.join(f'{k}: {a!r} then, {b!r} now' for k, (a, b) in changes.items())}); resuming would "
                    f"train its remaining epochs under settings its records do not show: add `{keep}` to continue "
                    f"it as it was, or fork=true to continue a copy under the new ones (nothing was changed)")
    if cfg.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"config key 'device' = {cfg.device!r}: CUDA is not available on this machine")
    check_writable(run_dir)
    import yaml
    from dataclasses import asdict

    (run_dir / "config.yaml").write_text(yaml.safe_dump(asdict(cfg), sort_keys=False))
    return run_dir


def run_summary(cfg: DIFFILRunConfig, metrics: dict) -> str:
    """What a finished run prints: its returns and where its outputs are."""
    run_dir = Path(cfg.out_dir)
    last = metrics["final_return_last10_mean"]
    lines = [f"\n{method_label(cfg.method)} {cfg.scenario.id} ({cfg.method}, seed {cfg.seed}): {metrics['epochs_done']} "
             f"epochs, {metrics['env_steps']} learner env steps, {metrics['wall_time_s']:.0f} s",
             f"  evaluation returns: {[round(r, 1) for r in metrics['eval_returns']]}"]
    if last is not None:
        lines.append(f"  mean of the last 10 evaluation episodes: {last:.1f}")
    lines.append(f"  metrics: {run_dir / 'metrics.json'}\n  checkpoint: {run_dir / 'checkpoint.pt'}\n"
                 f"  logs: {run_dir / 'logs'}")
    return "\n".join(lines)


# -------------------------------------------------------------------------------------------
# A user's mistake: one line, exit 2
# -------------------------------------------------------------------------------------------
#: the user's own ``HYDRA_FULL_ERROR`` while :func:`run_hydra_main` overrides the variable
_user_full_error: bool | None = None


def _full_error_requested() -> bool:
    if _user_full_error is not None:
        return _user_full_error
    return os.environ.get("HYDRA_FULL_ERROR") == "1"


def _one_line(text: str) -> str:
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def user_error_message(err: BaseException) -> str | None:
    """One line describing a user's configuration mistake, or ``None`` when ``err`` is not one.

    A user's mistake is a :class:`ConfigError`, a hydra composition error (an unknown key, a
    value that does not convert, an unknown config group option, an override that does not
    parse) or an omegaconf validation error.
    """
    from hydra.errors import CompactHydraException, MissingConfigException, OverrideParseException
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(err, ConfigError):
        return _one_line(err)
    if isinstance(err, MissingConfigException):
        # "In 'diffil': Could not find 'scenario/nope'" + the options of the group
        head = str(err).strip().splitlines()[0].strip()
        options = getattr(err, "options", None)
        return f"{head}; valid: {', '.join(options)}" if options else head
    if isinstance(err, OverrideParseException):
        return f"cannot parse the override {err.override!r}: {str(err).strip().splitlines()[0].strip()}"
    if isinstance(err, CompactHydraException):
        # hydra's "+key=value" hint does not apply: the schema refuses new keys
        lines = [line.strip() for line in str(err).splitlines()
                 if line.strip() and not line.strip().startswith(("To append to your config use", "See https://"))]
        msg = " ".join(lines).rstrip(".")
        cause = err.__cause__
        if isinstance(cause, OmegaConfBaseException):
            msg += f": {str(cause).strip().splitlines()[0].strip()}"
        moved = re.search(r"override '([\w.]+)'", msg)
        if moved and moved.group(1) in MOVED_KEYS:  # a key of the flat shape, now in its section
            msg += f"; it is now {MOVED_KEYS[moved.group(1)]!r}"
        return msg
    if isinstance(err, OmegaConfBaseException):
        msg = str(err).strip().splitlines()[0].strip()
        key = getattr(err, "full_key", None)
        return f"config key {key!r}: {msg}" if key else msg
    return None


@contextmanager
def exit_on_user_error() -> Iterator[None]:
    """Inside a hydra task function: a user's mistake raised in the block is printed as one
    line (``error: ...``) on stderr and the process exits with code 2; other exceptions pass.
    With ``HYDRA_FULL_ERROR=1`` nothing is caught."""
    try:
        yield
    except Exception as err:
        msg = None if _full_error_requested() else user_error_message(err)
        if msg is None:
            raise
        print(f"error: {msg}", file=sys.stderr)
        raise SystemExit(USER_ERROR_EXIT_CODE) from None


def _print_fault(err: BaseException, task_function: Callable | None) -> None:
    """The traceback of a real fault from the task function down (hydra's frames above it left
    out, as hydra itself prints it), and how to see all of it."""
    tb = err.__traceback__
    code = getattr(getattr(task_function, "__wrapped__", task_function), "__code__", None)
    start = tb
    while start is not None and start.tb_frame.f_code is not code:
        start = start.tb_next
    traceback.print_exception(type(err), err, start if start is not None else tb)
    sys.stderr.write("\nSet the environment variable HYDRA_FULL_ERROR=1 for a complete stack trace.\n")


def run_hydra_main(main: Callable[[], object], task_function: Callable | None = None) -> None:
    """Call a ``@hydra.main`` entry point so that hydra's composition errors (an unknown key, a
    wrong type, an unknown ``scenario=``) are one line and exit code 2, like our own
    :class:`ConfigError` (see :func:`exit_on_user_error` for the task function's part).

    Hydra prints its errors itself unless ``HYDRA_FULL_ERROR=1``; that variable is set while
    ``main`` runs so that they reach this function, which then prints a user's mistake as one
    line and a real fault with its traceback (from ``task_function`` down) and exits 1. When
    the user set ``HYDRA_FULL_ERROR=1``, everything is re-raised with its full traceback.
    """
    global _user_full_error
    user_full = _full_error_requested()
    previous = os.environ.get("HYDRA_FULL_ERROR")
    _user_full_error = user_full
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        main()
    except Exception as err:
        if user_full:
            raise
        msg = user_error_message(err)
        if msg is not None:
            print(f"error: {msg}", file=sys.stderr)
            raise SystemExit(USER_ERROR_EXIT_CODE) from None
        _print_fault(err, task_function)
        raise SystemExit(1) from None
    finally:
        _user_full_error = None
        if previous is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = previous
