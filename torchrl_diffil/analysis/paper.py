"""Reference numbers and tables for write-ups: the paper's Table 1, the shipped experts' table.

Nothing in training reads these: they sit beside results (run summaries, learning curves,
reports, the README) for comparison. How the paper's settings were read is in docs/design.md
(paper readings).
"""
from __future__ import annotations

from ..data.experts import EXPERTS_DIR, expert_info
from ..envs import ENV_SPECS

__all__ = ["PAPER_RESULTS", "TARGET_OVERRIDES", "scenario_target", "expert_table"]

#: Table 1 of the paper: scenario -> method -> (mean, std) of the final return.
PAPER_RESULTS: dict[str, dict[str, tuple[float, float]]] = {
    "ip-to-idp": {"diffil": (9358.51, 0.8558), "d3il": (9300.23, 271.39), "degail": (479.40, 173.06), "gwil": (461.79, 64.80), "tpil": (174.52, 52.30)},
    "idp-to-ip": {"diffil": (1000.00, 0.00), "d3il": (1000.00, 0.0), "degail": (27.00, 192.64), "gwil": (417.03, 60.00), "tpil": (11.07, 5.84)},
    "re3-to-re2": {"diffil": (-3.33, 0.80), "d3il": (-3.16, 0.73), "degail": (-6.43, 0.70), "gwil": (-11.57, 0.30), "tpil": (-9.71, 1.93)},
    "re2-to-re3": {"diffil": (-2.27, 0.56), "d3il": (-3.99, 1.35), "degail": (-10.05, 1.24), "gwil": (-9.84, 0.12), "tpil": (-10.09, 1.91)},
    "pend-to-cs": {"diffil": (739.51, 48.54), "d3il": (528.54, 106.55), "degail": (1.65, 1.02), "gwil": (0.00, 0.21), "tpil": (4.70, 14.56)},
    "pend-to-acrobot": {"diffil": (128.24, 40.58), "d3il": (62.51, 28.67), "degail": (3.96, 3.16), "gwil": (6.52, 6.46), "tpil": (3.77, 4.52)},
    "cs-to-pend": {"diffil": (803.50, 46.00), "d3il": (646.81, 127.35), "degail": (5.99, 17.48), "gwil": (0.21, 0.74), "tpil": (85.82, 165.01)},
    "cs-to-acrobot": {"diffil": (64.86, 25.79), "d3il": (53.97, 30.36), "degail": (2.66, 2.42), "gwil": (6.83, 7.81), "tpil": (0.54, 1.21)},
    "cheetah-to-walker": {"diffil": (2.84, 0.38), "d3il": (0.12, 0.07), "degail": (0.00, 0.00), "gwil": (-0.06, 0.06), "tpil": (0.00, 0.00)},
    "cheetah-to-hopper": {"diffil": (1.14, 0.19), "d3il": (0.16, 0.04), "degail": (-0.07, 0.07), "gwil": (-0.02, 0.04), "tpil": (0.02, 0.03)},
    "walker-to-cheetah": {"diffil": (4.54, 0.86), "d3il": (2.78, 0.61), "degail": (0.06, 0.13), "gwil": (-0.51, 0.13), "tpil": (1.38, 0.24)},
    "walker-to-hopper": {"diffil": (1.04, 0.28), "d3il": (0.68, 0.11), "degail": (0.00, 0.01), "gwil": (0.00, 0.03), "tpil": (0.00, 0.03)},
    "hopper-to-walker": {"diffil": (2.01, 0.19), "d3il": (-0.06, 0.02), "degail": (0.00, 0.01), "gwil": (-0.03, 0.05), "tpil": (0.00, 0.01)},
    "hopper-to-cheetah": {"diffil": (2.32, 0.58), "d3il": (0.22, 0.22), "degail": (0.50, 0.37), "gwil": (0.33, 0.35), "tpil": (0.00, 0.00)},
}

#: DIFF-IL targets set apart from "the paper's number less one σ" (the reliability issue's): with
#: σ ≈ 0 that is the task's ceiling (IDP-to-IP's 1000 is every step balanced) or above our own
#: target expert (IP-to-IDP's 9357.65 against the shipped idp expert's 9356.7).
TARGET_OVERRIDES: dict[str, float] = {"ip-to-idp": 9000.0, "idp-to-ip": 950.0}


def scenario_target(scenario: str, method: str = "diffil") -> float | None:
    """The figure a run of ``method`` on ``scenario`` is measured against: the paper's Table 1
    number less one σ (DIFF-IL: :data:`TARGET_OVERRIDES` where set); ``None`` when Table 1 has
    no such cell (docs/learning/protocol.md)."""
    if method == "diffil" and scenario in TARGET_OVERRIDES:
        return TARGET_OVERRIDES[scenario]
    paper = PAPER_RESULTS.get(scenario, {}).get(method)
    return paper[0] - paper[1] if paper else None


def expert_table() -> str:
    """Markdown table of every shipped expert: kind, budget, expert vs random return (the
    docs/measurements.md#source-experts; ``python recipes/install_expert.py --table``). MuJoCo returns also per step."""
    rows = ["| source env | kind | budget | expert return | random return |", "| --- | --- | --- | --- | --- |"]
    for env_id, spec in ENV_SPECS.items():
        if not (EXPERTS_DIR / f"{env_id}.json").exists():
            continue
        r = expert_info(env_id)
        if r["kind"] == "sac":
            t = r["training"]
            kind, budget = "torchrl SAC on states", f"{t['steps'] // 1000}K env steps, {t['wall_time_s'] / 60:.0f} min"
        else:
            kind, budget = f"scripted ({r['controller']})", "—"
        cells = []
        for who in ("expert", "random"):
            m, sd = r[f"{who}_return_mean"], r[f"{who}_return_std"]
            cell = f"{m:.1f} ± {sd:.1f}"
            if spec.family == "mujoco":
                cell += f" ({m / r['episode_length']:.2f}/step)"
            cells.append(cell)
        rows.append(f"| {env_id} | {kind} | {budget} | {cells[0]} | {cells[1]} |")
    return "\n".join(rows)
