"""The tiny run the trainer tests share: the recipe's smoke budget (read from its YAML, so the
tests and ``budget=smoke`` cannot drift apart) on pend-to-cs with a few model and SAC steps."""
from pathlib import Path

import yaml

from torchrl_diffil.trainers.config import BudgetConfig, DIFFILConfig, DIFFILRunConfig, SACConfig, ScenarioConfig

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "diffil.py"
SMOKE_BUDGET = yaml.safe_load((ROOT / "recipes" / "config" / "budget" / "smoke.yaml").read_text())
TINY_SCENARIO = dict(id="pend-to-cs", source="pend", target="cs", model_train_num=5, model_batch_size=8,
                     rl_train_num=5)
#: the same run as recipe overrides
#: (fp32 whatever the CPU: bf16=auto would make the numbers the tests pin depend on the machine)
TINY_OVERRIDES = ["budget=smoke", "scenario=pend-to-cs", "scenario.model_train_num=5", "scenario.model_batch_size=8",
                  "scenario.rl_train_num=5", "sac.batch_size=32", "progress=false", "threads_model=1",
                  "threads_rl=1", "bf16=false"]


def tiny_config(out_dir, data_dir, method: str = "diffil", budget: dict | None = None,
                scenario: dict | None = None, sac: dict | None = None, diffil: dict | None = None,
                **kw) -> DIFFILRunConfig:
    """``budget`` / ``scenario`` / ``sac`` / ``diffil``: fields changed from the tiny run's;
    ``kw``: run-level fields."""
    kw = {"progress": False, "threads_model": 1, "threads_rl": 1, "bf16": False, **kw}
    return DIFFILRunConfig(scenario=ScenarioConfig(**{**TINY_SCENARIO, **(scenario or {})}),
                           sac=SACConfig(**{"batch_size": 32, **(sac or {})}), diffil=DIFFILConfig(**(diffil or {})),
                           budget=BudgetConfig(**{**SMOKE_BUDGET, **(budget or {})}), method=method,
                           out_dir=str(out_dir), data_dir=str(data_dir), **kw)
