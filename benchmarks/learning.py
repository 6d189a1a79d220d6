"""Learning evidence: run (or resume) a long run of any method and commit a small summary of it.

    # start / continue (resumable: run the same command again after a kill)
    .venv/bin/python benchmarks/learning.py run --scenario cs-to-pend -- budget=paper budget.tl_init_size=10000
    # summarise what the run has done so far (any time, also while it runs)
    .venv/bin/python benchmarks/learning.py summarize --scenario cs-to-pend
    # a comparison method (or the oracle SAC line) in the same harness
    .venv/bin/python benchmarks/learning.py run --scenario cs-to-pend --method tpil -- budget=paper budget.epochs=50
    # the README table from committed results
    .venv/bin/python benchmarks/learning.py table -- cs-to-pend pend-to-cs pend-to-pend
    # the Table-1 comparison of committed results (recipes/report.py), into docs/learning/report
    .venv/bin/python benchmarks/learning.py report -- cs-to-pend_stable cs-to-pend_tpil cs-to-pend_oracle_sac
    # every generated table of README.md and docs/*.md again, each from the command in its marker
    .venv/bin/python benchmarks/learning.py readme
    # the stability study's table and figure (docs/notes/)
    .venv/bin/python benchmarks/learning.py study -- cs-to-pend_combo_s1 pend-to-cs_combo_recal
    .venv/bin/python benchmarks/learning.py study-plot --scenario cs-to-pend -- cs-to-pend_combo_s1 cs-to-pend_combo_recal_s1
    # one figure per scenario over its runs (seeds, methods)
    .venv/bin/python benchmarks/learning.py curves --scenario cs-to-pend -- cs-to-pend_stable cs-to-pend_stable_s1
    # a user scenario from a config directory outside the package (hydra's flags go through)
    .venv/bin/python benchmarks/learning.py run --scenario pend-to-pend_brg --tag stable -- --config-dir benchmarks/scenarios budget=paper
    # a view variant's run that renders exactly as a paper scenario, reported as that scenario's
    .venv/bin/python benchmarks/learning.py summarize --scenario pend-to-cs_d3il_view --tag stable --same-as pend-to-cs
    # a run stopped before its planned epochs says why (kept by later summaries)
    .venv/bin/python benchmarks/learning.py summarize --scenario pend-to-pend --tag stable --stopped "same-domain target met; slot freed"

Writes ``benchmarks/results/learning_<scenario>[_<method>][_<tag>][_s<seed>].json`` (the method
is named unless it is ``diffil``) (returns per epoch, env steps, wall
time, config, seed, random-policy and expert returns of the target for reference, how far
the run got) and ``benchmarks/results/learning_<scenario>.png``.
"""
from __future__ import annotations

import argparse
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


#: what a result JSON keeps of each epoch (the run's metrics.json keeps everything)
PER_EPOCH_KEYS = (
    "epoch", "env_steps", "eval/return", "eval/last10_mean", "eval/final_mean", "time/epoch_s", "time/wall_s",
    "model/wasserstein_frame", "model/wasserstein_seq", "model/gradient_penalty",
    "model/acc_seq_source_expert", "model/acc_seq_target_learner", "model/frame_label_target_learner",
    "reward/mean", "reward/std", "reward/frac_near_zero", "reward/frac_near_max", "reward/frac_near_min",
    "reward/corr_true",
    "labels/max_mode_gap", "labels/product_target_learner_eval", "labels/product_target_learner_train",
    "labels/product_source_expert_eval", "grad_encoder/generator", "grad_encoder/reconstruction",
    "grad_encoder/consistency", "grad_encoder/label_seq", "features/frame_std", "features/seq_std",
    "features/frame_gap_se_tl", "features/seq_gap_se_tl", "features/frame_var_min", "features/seq_var_min",
    "reward/learner_per_step", "reward/expert_per_step",
    "reward/true_progress", "reward/random_per_step", "labels/product_target_random_eval",
    "labels/product_source_random_eval", "memory/peak_rss_mib", "health/flags", "health/verdict",
    # the learner's side, for telling a SAC collapse from a reward failure; the model phase's share of the cost
    "sac/alpha", "sac/entropy", "time/model_s",
)


def run_dir(scenario: str, method: str, seed: int, tag: str = "") -> Path:
    return ROOT / "runs" / "learning" / scenario / (method + (f"_{tag}" if tag else "")) / f"seed{seed}"


def _name(a) -> str:
    method = f"_{a.method}" if a.method != "diffil" else ""
    return a.scenario + method + (f"_{a.tag}" if a.tag else "") + (f"_s{a.seed}" if a.seed else "")


def _split_hydra_options(extra: list[str]) -> tuple[list[str], list[str]]:
    """``(options, overrides)``: hydra's own flags (``--config-dir X``, ``-cd=X``) must come before
    the overrides, or its parser takes the overrides after them for unknown arguments."""
    options, overrides, i = [], [], 0
    while i < len(extra):
        tok = extra[i]
        if tok.startswith("-") and "=" not in tok and i + 1 < len(extra):
            options += extra[i:i + 2]
            i += 2
            continue
        (options if tok.startswith("-") else overrides).append(tok)
        i += 1
    return options, overrides


def cmd_run(a, extra):
    out = run_dir(a.scenario, a.method, a.seed, a.tag)
    options, overrides = _split_hydra_options(extra)
    args = [sys.executable, str(ROOT / "recipes" / "diffil.py"), *options, f"scenario={a.scenario}",
            f"method={a.method}", f"seed={a.seed}", f"out_dir={out}", *overrides]
    if (out / "checkpoint.pt").exists():
        args.append("resume=true")
    return subprocess.call(args, cwd=ROOT)


def cmd_summarize(a, extra):
    sys.path.insert(0, str(ROOT))
    from torchrl_diffil.runtime import machine_info, use_recipe_defaults

    use_recipe_defaults()  # before the env modules import mujoco
    from torchrl_diffil.analysis.curves import plot_learning_curve
    from torchrl_diffil.analysis.paper import PAPER_RESULTS
    from torchrl_diffil.data.experts import expert_info
    from torchrl_diffil.envs.scenarios import scenario_envs
    from torchrl_diffil.trainers.health import health_summary

    out = run_dir(a.scenario, a.method, a.seed, a.tag)
    m = json.loads((out / "metrics.json").read_text())
    same_as = getattr(a, "same_as", None)
    same_as = _check_same_as(m, same_as) if same_as else None
    scenario = same_as["scenario"] if same_as else a.scenario
    target = scenario_envs(scenario)[1]
    refs = {}
    try:
        info = expert_info(target)
        refs = {"target expert": info["expert_return_mean"], "target random policy": info["random_return_mean"]}
    except FileNotFoundError:
        pass
    paper = PAPER_RESULTS.get(scenario, {})  # none for the same-domain sanity scenarios
    render_revisions = m.get("render_revisions", {})
    if same_as:  # the run is reported as the paper scenario's, at its envs' current renderings
        render_revisions = {**render_revisions, **same_as["render_revisions"]}
    summary = {
        "scenario": scenario, "method": a.method, "tag": a.tag, "seed": m["seed"],
        "epochs_done": m["epochs_done"], "epochs_planned": m["epochs_planned"],
        "complete": m["epochs_done"] >= m["epochs_planned"], "env_steps": m["env_steps"],
        "wall_time_s": m["wall_time_s"], "final_return_last10_mean": m["final_return_last10_mean"],
        "best_epoch_return": max((r["eval/return"] for r in m["history"] if "eval/return" in r), default=None),
        # the summary is recomputed from the epochs' flags with the current definitions
        "final_eval": m.get("final_eval"), "health": health_summary(m["history"]),
        "per_epoch": [{k: r[k] for k in PER_EPOCH_KEYS if k in r} for r in m["history"]],
        "eval_returns": m["eval_returns"], "references": refs,
        "paper": {k: paper[k] for k in ("diffil", "d3il", a.method) if k in paper},
        "config": m["config"], "render_revisions": render_revisions,
        **({"same_as": same_as} if same_as else {}),
        "machine": machine_info(),
    }
    result = RESULTS / f"learning_{_name(a)}.json"
    # why a run stopped before its planned epochs: given once, kept by later summaries of the same
    # run until a resumption completes it
    previous = json.loads(result.read_text()).get("stop_reason") if result.exists() else None
    summary["stop_reason"] = a.stopped if a.stopped is not None else (None if summary["complete"] else previous)
    RESULTS.mkdir(parents=True, exist_ok=True)
    result.write_text(json.dumps(summary, indent=2))
    if "diffil" in paper:
        refs["paper DIFF-IL"] = paper["diffil"][0]
    plot_learning_curve(m, RESULTS / f"learning_{_name(a)}.png", refs)
    print(json.dumps({**{k: summary[k] for k in ("scenario", "tag", "seed", "epochs_done", "env_steps", "wall_time_s",
                                                 "final_return_last10_mean", "best_epoch_return", "stop_reason")},
                      "final_eval": summary["final_eval"], "health": summary["health"]}, indent=1))
    return 0


#: steps of the seeded episode on which ``summarize --same-as`` compares two envs frame by frame
SAME_AS_STEPS = 200


def _check_same_as(m: dict, scenario: str) -> dict:
    """``summarize --same-as <paper scenario>``: a run of a view variant (a user scenario whose
    envs file registers a copy of a paper env) is reported as a run of ``scenario`` only if its
    scenario hyperparameters are that scenario's and each of its envs that differs by id renders
    and steps identically to the paper env (:func:`~torchrl_diffil.envs.same_rendering` over one
    seeded episode). Anything else exits with the difference named and writes nothing."""
    import yaml

    from torchrl_diffil.envs import changed_registrations, render_revision, same_rendering
    from torchrl_diffil.envs.scenarios import is_paper_scenario, scenario_envs
    from torchrl_diffil.trainers.run import register_config_envs

    if not is_paper_scenario(scenario):
        sys.exit(f"--same-as {scenario}: not one of the paper's scenarios")
    run_s = m["config"]["scenario"]
    # the paper scenarios' files name no visual shifts: a copy must have none either
    unshifted = {"source_shifts": [], "target_shifts": []}
    ref = {**unshifted, **yaml.safe_load((ROOT / "recipes" / "config" / "scenario" / f"{scenario}.yaml").read_text())}
    run_values = {k: run_s.get(k, unshifted.get(k)) for k in ref}
    differ = {k: (run_values[k], v) for k, v in ref.items() if k not in ("id", "source", "target") and run_values[k] != v}
    if differ:
        sys.exit(f"--same-as {scenario}: the run's scenario hyperparameters differ (run, {scenario}): {differ}")
    envs = m["config"].get("envs")
    register_config_envs(str(ROOT / envs) if isinstance(envs, str) and not Path(envs).is_absolute() else envs)
    recorded = m.get("env_descriptions")  # absent in runs made before it was recorded
    pairs = list(zip((run_s["source"], run_s["target"]), scenario_envs(scenario)))
    used_directly = {mine for mine, theirs in pairs if mine == theirs}  # these keep the revision the run saw
    checks, revisions = {}, {}
    for mine, theirs in pairs:
        if mine == theirs:
            continue
        for then, now in changed_registrations(recorded or {}, [mine]).values():
            sys.exit(f"--same-as {scenario}: env {mine} is registered differently today than when the run "
                     f"ran (then: {then}; now: {now}): the check would not be of the run's view")
        check = same_rendering(mine, theirs, steps=SAME_AS_STEPS, seed=0)
        if not check["same"]:
            sys.exit(f"--same-as {scenario}: env {mine} is not {theirs}: {check}")
        checks[mine] = {"as": theirs, "description_recorded_by_run": recorded is not None, **check}
        if theirs not in used_directly:
            revisions[theirs] = render_revision(theirs)
    return {"scenario": scenario, "run_scenario": run_s["id"], "envs": checks, "render_revisions": revisions}


def cmd_table(a, extra):
    """The README's learning-evidence table from the committed result JSONs (``extra``: names)."""
    sys.path.insert(0, str(ROOT))
    from torchrl_diffil.objectives import method_label

    print("| run | method | seed | epochs done | learner env steps | wall time | mean of last 10 eval episodes "
          "| 10-episode mean (epoch) | healthy last 20 epochs | target random / expert | paper, this method "
          "| paper DIFF-IL | paper D3IL | run status |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    def fmt(p):
        return f"{p[0]:.1f} ± {p[1]:.1f}" if p else "—"

    for name in extra:
        r = json.loads((RESULTS / f"learning_{name}.json").read_text())
        refs, paper = r["references"], r["paper"]
        ref = f"{refs.get('target random policy', float('nan')):.1f} / {refs.get('target expert', float('nan')):.1f}"
        fe = r.get("final_eval")
        final = f"{fe['mean']:.1f} ({fe['epoch']})" if fe else "–"
        # runs from before the health diagnostics have no health summary
        health = r.get("health")
        healthy = "–" if not health or not health.get("flags_all") and health.get("corr_true_last_mean") is None \
            else ("yes" if health["healthy_last"] else "no")
        method = r.get("method", "diffil")
        own = ("= DIFF-IL" if method == "diffil" else fmt(paper.get(method))) if paper else "— (sanity run)"
        status = "complete" if r.get("complete") else (f"stopped: {r['stop_reason']}" if r.get("stop_reason")
                                                      else f"{r['epochs_done']} of {r['epochs_planned']} epochs so far")
        print(f"| {name} | {method_label(method)} | {r['seed']} | {r['epochs_done']} | {r['env_steps']:,} "
              f"| {r['wall_time_s'] / 60:.0f} min | {r['final_return_last10_mean']:.1f} | {final} "
              f"| {healthy} | {ref} | {own} | {fmt(paper.get('diffil')) if paper else '—'} | {fmt(paper.get('d3il'))} | {status} |")
    return 0


def cmd_report(a, extra):
    """The Table-1 comparison (``recipes/report.py``) of committed result JSONs (``extra``: names),
    written to ``docs/learning/report``: table, compute cost, equal-env-steps table and curves."""
    sys.path.insert(0, str(ROOT))
    from torchrl_diffil.analysis.report import write_report

    out = ROOT / "docs" / "learning" / "report"
    write_report([RESULTS / f"learning_{name}.json" for name in extra], out)
    print((out / "table.md").read_text())
    return 0


def cmd_study(a, extra):
    """The stability study's table (docs/notes/) from committed result JSONs (``extra``: names);
    with ``--upto N`` every run as it stood at epoch N (screens beside longer runs at equal epochs)."""
    sys.path.insert(0, str(ROOT))
    from torchrl_diffil.trainers.health import is_failure

    upto = getattr(a, "upto", None)

    print("| run | seed | epochs | last-10 mean | 10-episode mean (epoch) | max W_seq | max GP | mean label-mode gap "
          "| reward near 0 (mean share) | corr. with true reward (last 10 ep.) | epochs flagged: failures "
          "| of which reward exploited |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in extra:
        r = json.loads((RESULTS / f"learning_{name}.json").read_text())
        rows = [x for x in r["per_epoch"] if upto is None or x["epoch"] <= upto]
        last10 = r["final_return_last10_mean"] if upto is None else rows[-1]["eval/last10_mean"]
        fe = r.get("final_eval")
        if upto is not None:  # the last 10-episode evaluation up to that epoch
            fe = next(({"mean": x["eval/final_mean"], "epoch": x["epoch"]} for x in reversed(rows)
                       if x.get("eval/final_mean") is not None), None)

        def col(key, rows=rows):
            return [x[key] for x in rows if x.get(key) is not None]

        def fmt(v, f="{:.2f}"):
            return "–" if v is None else f.format(v)

        final = f"{fe['mean']:.1f} ({fe['epoch']})" if fe else "–"
        corr = col("reward/corr_true", rows[-10:])
        gaps, zeros = col("labels/max_mode_gap"), col("reward/frac_near_zero")
        # recomputed from the verdicts: health/failed was written with the definitions of its day
        verdicts = [[f.strip() for f in x.get("health/verdict", "").split(";")] for x in rows]
        failures = sum(1 for v in verdicts if any(is_failure(f) for f in v))
        # '–' for runs that predate the target-expert check
        exploited = (sum(1 for v in verdicts if any(f.startswith("reward exploited") for f in v))
                     if col("reward/expert_per_step") else None)
        print(f"| {name} | {r['seed']} | {len(rows)} | {last10:.1f} "
              f"| {final} "
              f"| {fmt(max(col('model/wasserstein_seq'), default=None), '{:.3g}')} "
              f"| {fmt(max(col('model/gradient_penalty'), default=None), '{:.3g}')} "
              f"| {fmt(sum(gaps) / len(gaps) if gaps else None)} | {fmt(sum(zeros) / len(zeros) if zeros else None)} "
              f"| {fmt(sum(corr) / len(corr) if corr else None)} | {failures} of {len(rows)} "
              f"| {fmt(exploited, '{}')} |")
    return 0


def cmd_study_plot(a, extra):
    """One figure of the study's runs (``extra``: result names): the running last-10 mean, the
    sequence critic's estimate and the GP, the correlation of the learned reward with the true
    one, per epoch. Written to ``benchmarks/results/study_<a.scenario>.png``."""
    sys.path.insert(0, str(ROOT))
    from torchrl_diffil.analysis.plotting import figure_factory, save_figure

    fig, axes = figure_factory().subplots(1, 4, figsize=(17, 3.6))
    panels = (("eval/last10_mean", "last-10 mean return", False), ("model/wasserstein_seq", "W_seq (critic estimate)", True),
              ("model/gradient_penalty", "gradient penalty", True), ("reward/corr_true", "corr(learned, true reward)", False))
    for name in extra:
        r = json.loads((RESULTS / f"learning_{name}.json").read_text())
        for ax, (key, title, log) in zip(axes, panels):
            pts = [(x["epoch"], x[key]) for x in r["per_epoch"] if x.get(key) is not None]
            if pts:
                ax.plot(*zip(*pts), label=name, lw=1.2)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("epoch")
            if log:
                ax.set_yscale("symlog", linthresh=1.0)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    out = save_figure(fig, RESULTS / f"study_{a.scenario}.png")
    print(out)
    return 0


def cmd_curves(a, extra):
    """The scenario's learning-curve figure from committed result JSONs (``extra``: result names,
    e.g. both seeds, or each method): per run the evaluation return per epoch (thin) and its running
    last-10 mean (thick), with the target's random / expert returns and the paper's DIFF-IL number.
    Written to ``benchmarks/results/curves_<a.scenario>.png``."""
    sys.path.insert(0, str(ROOT))
    from torchrl_diffil.analysis.plotting import figure_factory, save_figure
    from torchrl_diffil.analysis.results import earlier_renderings
    from torchrl_diffil.objectives import method_label

    fig, ax = figure_factory().subplots(figsize=(7, 4))
    refs = {}
    for i, name in enumerate(extra):
        r = json.loads((RESULTS / f"learning_{name}.json").read_text())
        rows = [x for x in r["per_epoch"] if x.get("eval/return") is not None]
        label = f"{method_label(r.get('method', 'diffil'))}, seed {r['seed']}" + (f" ({r['tag']})" if r.get("tag") else "")
        if r["scenario"] != a.scenario:  # e.g. a shifted variant of the scenario beside it
            label = f"{r['scenario']}: {label}"
        # a run on an env's earlier rendering, as the report labels its cells
        label += "".join(f"; {e} rendering {rev}" for e, rev in earlier_renderings(r).items())
        ax.plot([x["epoch"] for x in rows], [x["eval/return"] for x in rows], lw=0.6, alpha=0.45, color=f"C{i}")
        ax.plot([x["epoch"] for x in rows], [x["eval/last10_mean"] for x in rows], lw=2, color=f"C{i}", label=label)
        finals = [(x["epoch"], x["eval/final_mean"]) for x in r["per_epoch"] if x.get("eval/final_mean") is not None]
        if finals:
            ax.plot(*zip(*finals), ls="none", marker="D", ms=4, color=f"C{i}")
        refs = refs or {**r["references"], **({"paper DIFF-IL": r["paper"]["diffil"][0]} if "diffil" in r["paper"] else {})}
    for j, (label, value) in enumerate(refs.items()):
        ax.axhline(value, ls="--", lw=1, color="0.4" if "random" in label else f"C{len(extra) + j}",
                   label=f"{label}: {value:.1f}")
    ax.set_xlabel("epoch (1,000 learner env steps each)")
    ax.set_ylabel("evaluation return (true target reward)")
    ax.set_title(f"{a.scenario}: evaluation return (thin), last-10 mean (thick), 10-episode means (◆)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    print(save_figure(fig, RESULTS / f"curves_{a.scenario}.png"))
    return 0


GENERATED = re.compile(r"(<!-- generated by: (?P<cmd>.+?) -->\n)(?P<body>.*?)(<!-- end of generated table -->)", re.S)


def regenerate(text: str, run=None) -> str:
    """``text`` with every generated block (``<!-- generated by: CMD -->`` ... ``<!-- end of
    generated table -->``) replaced by what ``CMD`` prints, up to its first blank line (the table)."""
    def output(cmd: str) -> str:
        out = run(cmd) if run else subprocess.run(shlex.split(cmd), cwd=ROOT, check=True, capture_output=True,
                                                  text=True).stdout
        return out.split("\n\n", 1)[0].strip("\n") + "\n"

    return GENERATED.sub(lambda g: g.group(1) + output(g.group("cmd")) + g.group(4), text)


def cmd_readme(a, extra):
    """Regenerate the generated tables of README.md and docs/**/*.md from the committed results."""
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        text = path.read_text()
        new = regenerate(text)
        if new != text:
            path.write_text(new)
            print(f"updated {path.relative_to(ROOT)}")
    return 0


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("command", choices=["run", "summarize", "table", "study", "study-plot", "curves", "readme", "report"])
    p.add_argument("--scenario", default="cs-to-pend")
    p.add_argument("--method", default="diffil")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tag", default="", help="names a variant run (its own run dir and result files)")
    p.add_argument("--stopped", default=None, metavar="REASON",
                   help="summarize: why the run was stopped before its planned epochs (kept by later summaries; '' clears)")
    p.add_argument("--same-as", default=None, metavar="SCENARIO",
                   help="summarize: report a view variant's run as this paper scenario's, once its envs are "
                        "checked to render and step identically (the result keeps the run's own scenario id)")
    p.add_argument("--upto", type=int, default=None, metavar="EPOCH", help="study: every run as it stood at this epoch")
    argv = sys.argv[1:]
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    a = p.parse_args(argv)
    sys.exit({"run": cmd_run, "summarize": cmd_summarize, "table": cmd_table, "study": cmd_study,
              "study-plot": cmd_study_plot, "curves": cmd_curves, "readme": cmd_readme,
              "report": cmd_report}[a.command](a, extra))


if __name__ == "__main__":
    main()
