"""Learning evidence: a run directory summarised into a small result JSON that outlives it, and
the tables and figures drawn from such JSONs (the command line: ``recipes/results.py``).

A result JSON (``learning_<scenario>[_<method>][_<tag>][_s<seed>].json``) keeps a run's returns
per epoch, its health rows (:data:`PER_EPOCH_KEYS`), config, machine, the target's random and
expert returns and the paper's numbers, and why it stopped. Result files live in a results
directory's ``runs/`` (runs made to be reported) or ``study/`` (screens, forks, history).
"""
from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterable
from pathlib import Path

__all__ = ["PER_EPOCH_KEYS", "RESULT_KINDS", "result_name", "find_result", "load_results", "all_results",
           "summarize_run", "scenario_file_differences", "check_same_as", "runs_table", "study_table", "status_table", "study_figure",
           "curves_figure", "regenerate", "attach_analysis", "alignment_table", "protocol_record"]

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
    "sac/alpha", "sac/entropy", "time/model_s", "diffil/frozen",
    # D3IL: its pre-training's cost (built once per scenario, before the first epoch)
    "d3il/pretrain_wall_s",
)
#: the sub-directories of a results directory: runs made to be reported, and screens, forks, history
RESULT_KINDS = ("runs", "study")
#: steps of the seeded episode on which :func:`check_same_as` compares two envs frame by frame
SAME_AS_STEPS = 200


def result_name(scenario: str, method: str, tag: str = "", seed: int = 0) -> str:
    """``<scenario>[_<method>][_<tag>][_s<seed>]``: the method unless DIFF-IL, the seed unless 0."""
    return scenario + (f"_{method}" if method != "diffil" else "") + (f"_{tag}" if tag else "") + \
        (f"_s{seed}" if seed else "")


def find_result(name: str, results_dir: Path) -> Path:
    """The result JSON of ``name`` in ``results_dir``'s ``runs/`` or ``study/``."""
    paths = [Path(results_dir) / kind / f"learning_{name}.json" for kind in RESULT_KINDS]
    found = [p for p in paths if p.exists()]
    if len(found) != 1:
        raise FileNotFoundError(f"result {name!r}: {'none' if not found else 'two'} of "
                                f"{', '.join(str(p) for p in paths)}")
    return found[0]


def load_results(names: Iterable[str], results_dir: Path) -> list[tuple[str, dict]]:
    return [(n, json.loads(find_result(n, results_dir).read_text())) for n in names]


def all_results(results_dir: Path, kind: str = "runs") -> list[tuple[str, dict]]:
    """Every result JSON of ``results_dir/kind``, by name."""
    paths = sorted((Path(results_dir) / kind).glob("learning_*.json"))
    return [(p.stem[len("learning_"):], json.loads(p.read_text())) for p in paths]


def summarize_run(run_dir: Path, out: Path, *, tag: str = "", stopped: str | None = None, failure: bool = False,
                  same_as: dict | None = None, machine: dict | None = None) -> dict:
    """Writes the result JSON ``out`` (and the learning curve beside it, ``.png``) of the run in
    ``run_dir``; returns it. ``stopped``: why the run stopped before its planned epochs, kept by
    later summaries of the same run until a resumption completes it (``""`` clears it);
    ``failure``: that stop was for a failure, so the fixed-budget protocol counts the run with its
    value at the stop (kept with the reason).
    ``same_as``: :func:`check_same_as`'s record, to report a view copy's run as a paper scenario's.
    ``machine``: what the run was timed on when its ``metrics.json`` does not record it (runs from
    before its ``segments``: the summarizing machine, the same when summarized as it runs)."""
    from ..trainers.health import health_summary
    from .curves import paper_reference, plot_learning_curve, target_returns
    from .paper import PAPER_RESULTS

    m = json.loads((Path(run_dir) / "metrics.json").read_text())
    method = m["config"].get("method", m.get("method", "diffil"))
    scenario = same_as["scenario"] if same_as else m["config"]["scenario"]["id"]
    refs = target_returns(scenario)
    paper = PAPER_RESULTS.get(scenario, {})  # none for the same-domain sanity scenarios
    render_revisions = m.get("render_revisions", {})
    if same_as:  # the run is reported as the paper scenario's, at its envs' current renderings
        render_revisions = {**render_revisions, **same_as["render_revisions"]}
    summary = {
        "scenario": scenario, "method": method, "tag": tag, "seed": m["seed"],
        "epochs_done": m["epochs_done"], "epochs_planned": m["epochs_planned"],
        "complete": m["epochs_done"] >= m["epochs_planned"], "env_steps": m["env_steps"],
        "wall_time_s": m["wall_time_s"], "final_return_last10_mean": m["final_return_last10_mean"],
        "best_epoch_return": max((r["eval/return"] for r in m["history"] if "eval/return" in r), default=None),
        # the summary is recomputed from the epochs' flags with the current definitions
        "final_eval": m.get("final_eval"), "health": health_summary(m["history"]),
        "per_epoch": [{k: r[k] for k in PER_EPOCH_KEYS if k in r} for r in m["history"]],
        "eval_returns": m["eval_returns"], "references": refs,
        "paper": {k: paper[k] for k in ("diffil", "d3il", method) if k in paper},
        "config": m["config"], "render_revisions": render_revisions,
        **({"same_as": same_as} if same_as else {}),
        # the processes that trained it (commit, machine); runs from before they were recorded have none
        "segments": m.get("segments", []),
        "machine": next((seg["machine"] for seg in reversed(m.get("segments", [])) if seg.get("machine")),
                        machine or {}),
    }
    out = Path(out)
    previous = json.loads(out.read_text()) if out.exists() else {}
    clash = _another_run(previous, summary)
    if clash:
        raise ValueError(f"{out} holds another run's result ({clash}); it is left as it is: give this run its own "
                         "--tag, or move that file away first")
    if "analysis" in previous:  # recipes/analyze.py's numbers of a checkpoint of this run, with its epoch
        summary["analysis"] = previous["analysis"]
    if stopped is not None:
        summary["stop_reason"], summary["stopped_for_failure"] = stopped, bool(failure and stopped)
    elif summary["complete"]:
        summary["stop_reason"], summary["stopped_for_failure"] = None, False
    else:
        summary["stop_reason"] = previous.get("stop_reason")
        summary["stopped_for_failure"] = previous.get("stopped_for_failure", False)
    summary["protocol"] = protocol_record(summary)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=2))
    plot_learning_curve(m, out.with_suffix(".png"), {**refs, **paper_reference(scenario, paper)})
    return summary


def protocol_record(result: dict) -> dict:
    """The fixed-budget protocol's numbers of a result JSON (docs/learning/protocol.md), stored
    in it under ``protocol`` so that the JSON says whether the run counts and its curve held."""
    from .results import _as_metrics
    from .tables import run_protocol

    return run_protocol(_as_metrics(result))


def _another_run(previous: dict, summary: dict) -> str:
    """Why ``previous`` (a stored result JSON) is not an earlier summary of the run ``summary``
    describes, or ``""``: a run's evaluation returns only grow, so an earlier summary of it has
    no more epochs and its returns begin the new ones."""
    if not previous:
        return ""
    old, new = previous.get("eval_returns", []), summary["eval_returns"]
    if previous.get("epochs_done", 0) > summary["epochs_done"]:
        return f"{previous['epochs_done']} epochs stored, this run has {summary['epochs_done']}"
    if old != new[:len(old)]:
        return "its evaluation returns are not this run's"
    return ""


def attach_analysis(result: Path, analysis: dict, *, scenario: str, method: str, seed: int,
                    eval_returns: list) -> dict:
    """Stores ``analysis`` (:mod:`recipes/analyze.py`'s numbers of a checkpoint) under the key
    ``"analysis"`` of the result JSON ``result``, after checking that the result is of the same
    run: its scenario, method and seed, and evaluation returns of which the checkpoint's are a
    beginning (or the other way round, for a result summarized before the checkpoint). Raises
    ``ValueError`` and leaves the file as it is otherwise."""
    path = Path(result)
    stored = json.loads(path.read_text())
    mine = {"scenario": scenario, "method": method, "seed": seed}
    theirs = {k: stored.get(k) for k in mine}
    if stored.get("same_as"):  # a view copy reported as a paper scenario's
        theirs["scenario"] = scenario if stored["same_as"].get("run_scenario") == scenario else theirs["scenario"]
    if mine != theirs:
        raise ValueError(f"{path} is the result of {theirs}, not of the analysed run {mine}; it is left as it is")
    old = stored.get("eval_returns", [])
    if any(abs(a - b) > 1e-4 + 1e-5 * abs(a) for a, b in zip(old, eval_returns)):  # float32 in checkpoints
        raise ValueError(f"{path}: its evaluation returns are not the analysed checkpoint's; it is left as it is")
    stored["analysis"] = analysis
    path.write_text(json.dumps(stored, indent=2))
    return stored


def scenario_file_differences(run_scenario: dict, scenario: str, scenario_dir: Path, *,
                              recorded_only: bool = True) -> dict:
    """The hyperparameters of a run's stored scenario section that differ from today's
    ``scenario_dir/<scenario>.yaml``, ``{key: (run's, file's)}`` (id and envs aside; the paper
    scenarios' files name no visual shifts). ``recorded_only``: a key the stored section lacks is
    not compared (it predates the key); otherwise it counts as unset."""
    import yaml

    unshifted = {"source_shifts": [], "target_shifts": []}
    ref = {**unshifted, **yaml.safe_load((Path(scenario_dir) / f"{scenario}.yaml").read_text())}
    keys = [k for k in ref if k not in ("id", "source", "target") and (k in run_scenario or not recorded_only)]
    return {k: (run_scenario.get(k, unshifted.get(k)), ref[k]) for k in keys
            if run_scenario.get(k, unshifted.get(k)) != ref[k]}


def check_same_as(m: dict, scenario: str, scenario_dir: Path, base_dir: Path, steps: int = SAME_AS_STEPS) -> dict:
    """Whether a run of a view variant (a user scenario whose envs file registers a copy of a
    paper env) may be reported as a run of the paper scenario ``scenario``: its scenario
    hyperparameters must be ``scenario_dir/<scenario>.yaml``'s and each of its envs that differs
    by id must render and step identically to the paper env
    (:func:`~torchrl_diffil.envs.same_rendering` over one seeded episode). Returns the record the
    result keeps; raises ``ValueError`` naming the difference otherwise. ``base_dir``: what a
    relative ``envs`` path in the run's config is relative to."""
    from ..envs import changed_registrations, render_revision, same_rendering
    from ..envs.scenarios import is_paper_scenario, scenario_envs
    from ..trainers.run import register_config_envs

    if not is_paper_scenario(scenario):
        raise ValueError(f"--same-as {scenario}: not one of the paper's scenarios")
    run_s = m["config"]["scenario"]
    differ = scenario_file_differences(run_s, scenario, scenario_dir, recorded_only=False)
    if differ:
        raise ValueError(f"--same-as {scenario}: the run's scenario hyperparameters differ (run, {scenario}): {differ}")
    envs = m["config"].get("envs")
    register_config_envs(str(Path(base_dir) / envs) if isinstance(envs, str) and not Path(envs).is_absolute() else envs)
    recorded = m.get("env_descriptions")  # absent in runs made before it was recorded
    pairs = list(zip((run_s["source"], run_s["target"]), scenario_envs(scenario)))
    used_directly = {mine for mine, theirs in pairs if mine == theirs}  # these keep the revision the run saw
    checks, revisions = {}, {}
    for mine, theirs in pairs:
        if mine == theirs:
            continue
        for then, now in changed_registrations(recorded or {}, [mine]).values():
            raise ValueError(f"--same-as {scenario}: env {mine} is registered differently today than when the run "
                             f"ran (then: {then}; now: {now}): the check would not be of the run's view")
        check = same_rendering(mine, theirs, steps=steps, seed=0)
        if not check["same"]:
            raise ValueError(f"--same-as {scenario}: env {mine} is not {theirs}: {check}")
        checks[mine] = {"as": theirs, "description_recorded_by_run": recorded is not None, **check}
        if theirs not in used_directly:
            revisions[theirs] = render_revision(theirs)
    return {"scenario": scenario, "run_scenario": run_s["id"], "envs": checks, "render_revisions": revisions}


def _status(r: dict) -> str:
    if r.get("complete"):
        return "complete"
    return f"stopped: {r['stop_reason']}" if r.get("stop_reason") else \
        f"{r['epochs_done']} of {r['epochs_planned']} epochs so far"


def runs_table(results: list[tuple[str, dict]]) -> str:
    """One row per result: what it ran, its paper measure, its last 10-episode mean, its health
    over the last 20 epochs, the target's references and the paper's numbers, its status."""
    from ..objectives import method_label

    def fmt(p):
        return f"{p[0]:.1f} ± {p[1]:.1f}" if p else "—"

    lines = ["| run | method | seed | epochs done | learner env steps | wall time | mean of last 10 eval episodes "
             "| 10-episode mean (epoch) | healthy last 20 epochs | target random / expert | paper, this method "
             "| paper DIFF-IL | paper D3IL | run status |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, r in results:
        refs, paper = r["references"], r["paper"]
        ref = " / ".join("—" if refs.get(k) is None else f"{refs[k]:.1f}" for k in ("target random policy", "target expert"))
        fe = r.get("final_eval")
        final = f"{fe['mean']:.1f} ({fe['epoch']})" if fe else "–"
        # runs from before the health diagnostics have no health summary
        health = r.get("health")
        healthy = "–" if not health or not health.get("flags_all") and health.get("corr_true_last_mean") is None \
            else ("yes" if health["healthy_last"] else "no")
        method = r.get("method", "diffil")
        own = ("= DIFF-IL" if method == "diffil" else fmt(paper.get(method))) if paper else "— (sanity run)"
        lines.append(f"| {name} | {method_label(method)} | {r['seed']} | {r['epochs_done']} | {r['env_steps']:,} "
                     f"| {r['wall_time_s'] / 60:.0f} min | {r['final_return_last10_mean']:.1f} | {final} "
                     f"| {healthy} | {ref} | {own} | {fmt(paper.get('diffil')) if paper else '—'} "
                     f"| {fmt(paper.get('d3il'))} | {_status(r)} |")
    return "\n".join(lines) + "\n"


def study_table(results: list[tuple[str, dict]], upto: int | None = None) -> str:
    """The stability study's view of each result (its critics, labels, reward and flags); with
    ``upto`` every run as it stood at that epoch (screens beside longer runs at equal epochs)."""
    from ..trainers.health import is_failure

    def fmt(v, f="{:.2f}"):
        return "–" if v is None else f.format(v)

    lines = ["| run | seed | epochs | last-10 mean | 10-episode mean (epoch) | max W_seq | max GP | mean label-mode gap "
             "| reward near 0 (mean share) | corr. with true reward (last 10 ep.) | epochs flagged: failures "
             "| of which reward exploited |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, r in results:
        rows = [x for x in r["per_epoch"] if upto is None or x["epoch"] <= upto]
        last10 = r["final_return_last10_mean"] if upto is None else rows[-1]["eval/last10_mean"]
        fe = r.get("final_eval")
        if upto is not None:  # the last 10-episode evaluation up to that epoch
            fe = next(({"mean": x["eval/final_mean"], "epoch": x["epoch"]} for x in reversed(rows)
                       if x.get("eval/final_mean") is not None), None)

        def col(key, rows=rows):
            return [x[key] for x in rows if x.get(key) is not None]

        final = f"{fe['mean']:.1f} ({fe['epoch']})" if fe else "–"
        corr = col("reward/corr_true", rows[-10:])
        gaps, zeros = col("labels/max_mode_gap"), col("reward/frac_near_zero")
        # recomputed from the verdicts: health/failed was written with the definitions of its day
        verdicts = [[f.strip() for f in x.get("health/verdict", "").split(";")] for x in rows]
        failures = sum(1 for v in verdicts if any(is_failure(f) for f in v))
        # '–' for runs that predate the target-expert check
        exploited = (sum(1 for v in verdicts if any(f.startswith("reward exploited") for f in v))
                     if col("reward/expert_per_step") else None)
        lines.append(f"| {name} | {r['seed']} | {len(rows)} | {last10:.1f} | {final} "
                     f"| {fmt(max(col('model/wasserstein_seq'), default=None), '{:.3g}')} "
                     f"| {fmt(max(col('model/gradient_penalty'), default=None), '{:.3g}')} "
                     f"| {fmt(sum(gaps) / len(gaps) if gaps else None)} "
                     f"| {fmt(sum(zeros) / len(zeros) if zeros else None)} "
                     f"| {fmt(sum(corr) / len(corr) if corr else None)} | {failures} of {len(rows)} "
                     f"| {fmt(exploited, '{}')} |")
    return "\n".join(lines) + "\n"


def status_table(results: list[tuple[str, dict]], method: str = "diffil") -> str:
    """Where ``method`` stands on each of the paper's scenarios, from ``results``: the target
    (:func:`~torchrl_diffil.analysis.paper.scenario_target`), the runs on today's defaults and renderings that count
    under the fixed-budget protocol (:func:`~torchrl_diffil.analysis.tables.run_protocol`) with
    their mean and whether it meets the target, and the best reading of the runs that do not
    count (stopped on success, cut short, or on an earlier rendering or another setting)."""
    from ..envs import SCENARIOS
    from .common import scenario_title
    from .paper import scenario_target
    from .results import _as_metrics, run_budget, run_value
    from .tables import run_protocol

    lines = ["| scenario | target | runs that count | their mean | target | "
             "other runs: best last-10 mean (runs) |", "| --- | ---: | ---: | ---: | --- | ---: |"]
    for scenario in SCENARIOS:
        target = scenario_target(scenario, method)
        runs = [_as_metrics(r) for _, r in results if r["scenario"] == scenario and r.get("method", "diffil") == method]
        # a run counts when it is on today's defaults and renderings and the protocol counts it
        counts = [";" not in run_budget(m) and run_protocol(m)["counts"] for m in runs]
        counted = [v for m, c in zip(runs, counts) if c and (v := run_value(m)) is not None]
        others = [v for m, c in zip(runs, counts) if not c and (v := run_value(m)) is not None]
        mean = sum(counted) / len(counted) if counted else None
        verdict = "no run counts yet" if mean is None else \
            ("met" if target is not None and mean >= target else "missed") + (f" ({len(counted)} of 3 seeds)"
                                                                               if len(counted) < 3 else "")
        lines.append(f"| {scenario_title(scenario)} | {'—' if target is None else f'{target:.2f}'} | {len(counted)} "
                     f"| {'—' if mean is None else f'{mean:.2f}'} | {verdict} "
                     f"| {f'{max(others):.2f} ({len(others)})' if others else '—'} |")
    return "\n".join(lines) + "\n"


def alignment_table(results: list[tuple[str, dict]]) -> str:
    """What the analysis figures of each result's checkpoint show, as numbers (its ``"analysis"``,
    :func:`attach_analysis`): per-frame and sequence features' nearest neighbours (all points:
    the share of target points whose nearest is a source point; among the source's points only:
    TL onto SE, TR onto SR), and the learned reward against the true one on a TL and a TR episode."""
    def pct(v):
        return "–" if v is None else f"{100 * v:.0f} %"

    lines = ["| run | epoch | features | target → source NN | TL → SE (among source) | TR → SR (among source) "
             "| TL episode: true return / learned sum / corr. | TR episode: true / learned / corr. | figures |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, r in results:
        a = r.get("analysis")
        if not a:
            raise ValueError(f"{name} has no analysis: run recipes/analyze.py <run_dir> --result <its JSON> first")
        reward = a.get("reward", {})

        def ep(key, reward=reward):
            e = reward.get(key)
            return "–" if not e else f"{e['true_return']:.1f} / {e['learned_return']:.1f} / " + \
                ("–" if e["reward_true_reward_corr"] is None else f"{e['reward_true_reward_corr']:.2f}")

        for kind in ("frame", "sequence"):
            t = a.get("tsne", {}).get(kind)
            if not t:
                continue
            src = t.get("nearest_source_buffer_shares", {})
            lines.append(f"| {name} | {a['epoch']} | {kind} | {pct(t['cross_domain_nn_rate'])} "
                         f"| {pct(src.get('target_learner', {}).get('source_expert'))} "
                         f"| {pct(src.get('target_random', {}).get('source_random'))} | {ep('TL')} | {ep('TR')} "
                         f"| `{a.get('figures', '–')}` |")
    return "\n".join(lines) + "\n"


def study_figure(results: list[tuple[str, dict]], out: Path) -> Path:
    """The running last-10 mean, the sequence critic's estimate, the GP and the learned reward's
    correlation with the true one, per epoch, one line per result."""
    from .plotting import figure_factory, save_figure

    fig, axes = figure_factory().subplots(1, 4, figsize=(17, 3.6))
    panels = (("eval/last10_mean", "last-10 mean return", False),
              ("model/wasserstein_seq", "W_seq (critic estimate)", True),
              ("model/gradient_penalty", "gradient penalty", True),
              ("reward/corr_true", "corr(learned, true reward)", False))
    for name, r in results:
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
    return save_figure(fig, out)


def curves_figure(results: list[tuple[str, dict]], scenario: str, out: Path) -> Path:
    """One scenario's learning curves: per result the evaluation return per epoch (thin), its
    running last-10 mean (thick) and the 10-episode means (◆), with the target's random and
    expert returns and the paper's DIFF-IL number."""
    from ..objectives import method_label
    from .curves import paper_reference
    from .plotting import figure_factory, save_figure
    from .results import earlier_renderings

    fig, ax = figure_factory().subplots(figsize=(7, 4))
    refs = {}
    for i, (_, r) in enumerate(results):
        rows = [x for x in r["per_epoch"] if x.get("eval/return") is not None]
        label = f"{method_label(r.get('method', 'diffil'))}, seed {r['seed']}" + (f" ({r['tag']})" if r.get("tag") else "")
        if r["scenario"] != scenario:  # e.g. a shifted variant of the scenario beside it
            label = f"{r['scenario']}: {label}"
        # a run on an env's earlier rendering, as the report labels its cells
        label += "".join(f"; {e} rendering {rev}" for e, rev in earlier_renderings(r).items())
        ax.plot([x["epoch"] for x in rows], [x["eval/return"] for x in rows], lw=0.6, alpha=0.45, color=f"C{i}")
        ax.plot([x["epoch"] for x in rows], [x["eval/last10_mean"] for x in rows], lw=2, color=f"C{i}", label=label)
        finals = [(x["epoch"], x["eval/final_mean"]) for x in r["per_epoch"] if x.get("eval/final_mean") is not None]
        if finals:
            ax.plot(*zip(*finals), ls="none", marker="D", ms=4, color=f"C{i}")
        refs = refs or {**r["references"], **paper_reference(r["scenario"], r["paper"])}
    for j, (label, value) in enumerate(refs.items()):
        ax.axhline(value, ls="--", lw=1, color="0.4" if "random" in label else f"C{len(results) + j}",
                   label=f"{label}: {value:.1f}")
    ax.set_xlabel("epoch (1,000 learner env steps each)")
    ax.set_ylabel("evaluation return (true target reward)")
    ax.set_title(f"{scenario}: evaluation return (thin), last-10 mean (thick), 10-episode means (◆)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, out)


_GENERATED = re.compile(r"(<!-- generated by: (?P<cmd>.+?) -->\n)(?P<body>.*?)(<!-- end of generated table -->)", re.S)


def regenerate(text: str, render: Callable[[str], str]) -> str:
    """``text`` with every generated block (``<!-- generated by: CMD -->`` ... ``<!-- end of
    generated table -->``) replaced by ``render(CMD)`` up to its first blank line (the table)."""
    def output(cmd: str) -> str:
        return render(cmd).split("\n\n", 1)[0].strip("\n") + "\n"

    return _GENERATED.sub(lambda g: g.group(1) + output(g.group("cmd")) + g.group(4), text)
