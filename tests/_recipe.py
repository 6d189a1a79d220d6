"""``recipes/diffil.py`` imported as a module (its ``build``, ``train``, ``run_diffil``), and the
epoch's phases on a built run with the arguments the recipe's loop passes them."""
import importlib.util
import os
from pathlib import Path

from torchrl_diffil.trainers import imitation as il

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "diffil.py"


def _load():
    # the recipe applies its process defaults on import: keep this test process as it is
    environ = dict(os.environ)
    try:
        spec = importlib.util.spec_from_file_location("diffil_recipe", RECIPE)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        os.environ.clear()
        os.environ.update(environ)
    return mod


recipe = _load()
build, train, run_diffil = recipe.build, recipe.train, recipe.run_diffil


def fill(run):
    il.fill_target_learner(run.cfg, run.replay.target_learner)


def model_phase(run):
    s = run.cfg.scenario
    return il.model_phase(run.learner, run.replay.model, run.learner.model_steps(s.model_train_num),
                          s.model_batch_size, run.device,
                          il.finite_check(run.cfg.on_nan, lambda: run.epoch))


def relabel(run):
    return il.relabel(run.learner, run.buffers, run.replay.recalibration, run.cfg.scenario.model_batch_size,
                      run.device, run.cfg.method, run.epoch)


def health(run, rewards):
    return il.health_row(run.learner, run.buffers, run.health_rows, run.replay.diagnostics, rewards,
                         batch_size=run.cfg.scenario.model_batch_size, device=run.device, epoch=run.epoch + 1,
                         newest=run.cfg.budget.env_steps_per_epoch, env_steps=run.env_steps,
                         horizon=il.eval_horizon(run.cfg))


def evaluate(run):
    return il.evaluate(run.cfg, run.eval_env, run.sac.actor, run.epoch, run.eval_returns)[0]
