"""Health of a run, for every method: the learned reward's per-epoch diagnostics and a verdict.

A DIFF-IL run can look alive (losses finite, returns moving) while its reward is useless:
every ``B^TL`` row rewarded ``0`` or ``-ln eps``, label nets that read differently in the
BatchNorm mode the reward uses (running statistics) and the one the losses train in (batch
statistics), or a critic that has lost its Lipschitz constraint. These functions measure
each of those (DIFF-IL's own label and feature diagnostics live with its learner,
:mod:`~torchrl_diffil.trainers.learners.diffil`), :func:`health_flags` turns one epoch's
measurements into named problems, and :func:`health_summary` says whether a run was healthy (``docs/stability.md`` explains each
threshold and shows the runs it was calibrated on).

None of these functions changes the models, their BatchNorm statistics or any RNG stream the
training uses: diagnostics draw their own batches and copy BatchNorm buffers.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch


__all__ = [
    "reward_distribution",
    "reward_exploitation",
    "true_reward_per_step",
    "health_flags",
    "health_summary",
    "is_failure",
    "FAILURES",
    "REWARD_NEAR_ZERO",
    "REWARD_FLOOR_NATS",
    "MODE_GAP_LIMIT",
    "GP_LIMIT",
    "SATURATED_SHARE",
]

#: a reward below this is "near 0" (label product F_s·F_f below ~1e-3)
REWARD_NEAR_ZERO = 1e-3
#: a reward above this share of the top of its range (``-ln eps``) is "near -ln eps" (label product within ~eps**0.5 of 1)
REWARD_NEAR_MAX_SHARE = 0.5
#: a signed reward within this many nats of its floor ``ln eps`` is "near ln eps" (``D`` below 10 eps,
#: where eps itself flattens the reward's differences; half the floor still ranks rows: DeGAIL
#: pend-to-cs rewarded -9.4 +- 0.6, r=0.5-0.8 with the true reward, while it learned)
REWARD_FLOOR_NATS = math.log(10.0)
#: share of B^TL rows near one end that makes the reward "saturated"
SATURATED_SHARE = 0.9
#: largest |mean label (eval mode) - mean label (train mode)| of any net and buffer that is healthy
MODE_GAP_LIMIT = 0.25
#: mean (||grad D|| - 1)^2 above this: the critic is far from 1-Lipschitz
GP_LIMIT = 1.0
#: a critic estimate (or GP) above this that also grew CRITIC_GROWTH-fold in CRITIC_WINDOW epochs is diverging
CRITIC_LARGE = 50.0
CRITIC_GROWTH = 3.0
CRITIC_WINDOW = 10
#: a correlation with the true reward below this is flagged (a warning, not a failure)
CORRELATION_MIN = 0.05
#: a learner rewarded above the target expert while below this share of the way from random to
#: the expert in true reward is exploiting the learned reward
EXPLOIT_PROGRESS = 0.5
#: a learner whose true progress falls below COLLAPSE_PROGRESS after reaching EXPLOIT_PROGRESS
#: within the last CRITIC_WINDOW epochs has collapsed (a warning: the reward may still be sound)
COLLAPSE_PROGRESS = 0.1
#: random target behaviour (B^TR) rewarded above this share of the target expert's reward (or,
#: for an expert rewarded at or below 0, above the expert) is paid like expert behaviour
RANDOM_SHARE = 0.5

#: flag prefixes that mean the run is unhealthy. The rest are warnings: a gradient penalty held
#: above GP_LIMIT (a critic steeper than 1-Lipschitz, as Eq. A.1's placement with a large
#: lambda_disc allows) is reported but is a failure only once it keeps growing ("critic diverging")
FAILURES = ("critic diverging", "reward saturated", "reward constant", "label modes disagree", "reward exploited")


def reward_distribution(rewards: torch.Tensor, true_rewards: torch.Tensor | None,
                        reward_range: tuple[float, float] | None) -> dict:
    """Mean, std, shares near each end of the reward's range ``(low, high)``, and the Pearson
    correlation with the true target reward (stored in ``B^TL`` for evaluation only; it never
    trains anything).

    An end at ``0`` is where the reward is linear in the discriminator's probability
    (``-log(1 - p) ~ p``): a reward within :data:`REWARD_NEAR_ZERO` of it is near it
    (``reward/frac_near_zero``). A top at ``-ln eps`` (DIFF-IL's range is ``(0, -ln eps)``): a
    reward past :data:`REWARD_NEAR_MAX_SHARE` of it (``reward/frac_near_max``). A floor at
    ``ln eps`` (a signed GAIL reward ``log D - log(1 - D)``): a reward within
    :data:`REWARD_FLOOR_NATS` of it (``reward/frac_near_min``: ``D`` below ~10 eps for the row).

    ``reward_range=None`` (a reward without a bounded range, e.g. the true reward of
    ``oracle_sac``): no saturation shares. The correlation is ``None`` when either reward is
    constant (it is undefined there).
    """
    r = rewards.detach().flatten().double()
    out = {
        "reward/mean": float(r.mean()), "reward/std": float(r.std()) if r.numel() > 1 else 0.0,
        "reward/max": float(r.max()), "reward/min": float(r.min()),
        "reward/corr_true": None,
    }
    for end in reward_range or ():
        if end == 0:
            out["reward/frac_near_zero"] = float((r.abs() < REWARD_NEAR_ZERO).double().mean())
        elif end > 0:
            out["reward/frac_near_max"] = float((r > REWARD_NEAR_MAX_SHARE * end).double().mean())
        else:
            out["reward/frac_near_min"] = float((r < end + REWARD_FLOOR_NATS).double().mean())
    if true_rewards is not None:
        t = true_rewards.detach().flatten().double()
        if t.shape != r.shape:
            raise ValueError(f"reward_distribution: {r.numel()} learned rewards for {t.numel()} true rewards")
        rc, tc = r - r.mean(), t - t.mean()
        denom = float(rc.norm() * tc.norm())
        if denom > 0:
            out["reward/corr_true"] = float((rc * tc).sum()) / denom
    return out


def true_reward_per_step(reward: torch.Tensor, terminated: torch.Tensor, step_count: torch.Tensor,
                         horizon: int | None = None) -> float:
    """Rows' true reward per step of a ``horizon``-step episode: their rewards' sum over the rows
    plus, for each episode that terminated before ``horizon`` steps, the steps it did not live to
    (at reward 0). On a target whose episode ends on failure (ip, idp: 1 per step alive) a short
    episode then scores below a long one, as its return does (``eval/return_per_step`` is the
    return over the evaluation's horizon); where no episode terminates, or ``horizon`` is
    ``None``, it is the rows' mean. ``terminated``: the row's transition ended its episode;
    ``step_count``: 0 at reset."""
    missing = torch.zeros((), dtype=torch.float64)
    if horizon is not None:
        term = terminated.reshape(-1).bool()
        missing = (horizon - step_count.reshape(-1)[term].double() - 1).clamp_min(0).sum()
    return float(reward.double().sum() / (reward.numel() + missing))


def reward_exploitation(learned_learner: torch.Tensor, true_learner: float, learned_expert: torch.Tensor,
                        true_expert: float, true_random: float,
                        learned_random: torch.Tensor | None = None) -> dict:
    """Does the learned reward rank the learner above the target task's own expert while the
    true reward ranks it far below? (Evaluation only: the target expert's rows and every true
    reward are never trained on.)

    ``reward/learner_per_step`` and ``reward/expert_per_step``: mean learned reward of the
    learner's newest ``B^TL`` rows and of the target expert's rows; ``reward/true_progress``:
    where the learner's true reward per step (``true_learner``) lies between ``B^TR``'s
    (``true_random``, 0) and the expert's (``true_expert``, 1), each per step of its episodes'
    horizon (:func:`true_reward_per_step`; a tensor of per-row rewards is read as its mean). A
    healthy reward cannot be raised above the expert's by behaviour the true reward scores low;
    ``docs/stability.md`` shows the pend-to-cs runs this separates.
    ``reward/random_per_step`` (when ``learned_random``, the learned reward of ``B^TR`` rows, is
    given): the mean reward random target behaviour earns, for "reward pays random behaviour".
    """
    t_l, t_e = (float(torch.as_tensor(t).double().mean()) for t in (true_learner, true_expert))
    span = t_e - true_random
    out = {
        "reward/learner_per_step": float(learned_learner.double().mean()),
        "reward/expert_per_step": float(learned_expert.double().mean()),
        "reward/true_progress": (t_l - true_random) / span if abs(span) > 1e-12 else None,
        # the scale of true_progress, for placing the evaluation's return on it ("learner collapsed")
        "reward/true_random_per_step": true_random, "reward/true_expert_per_step": t_e,
    }
    if learned_random is not None:
        out["reward/random_per_step"] = float(learned_random.double().mean())
    return out


#: how the verdict names DIFF-IL's critic estimates (others by their key)
_CRITIC_NAMES = {"model/wasserstein_frame": "frame W", "model/wasserstein_seq": "seq W", "model/gradient_penalty": "GP"}


def eval_progress(row: dict) -> float | None:
    """Where the epoch's evaluation return lies between random target behaviour (0) and the
    target expert (1) per step, on :func:`reward_exploitation`'s true-reward scale; ``None``
    without an evaluation or that scale in the row."""
    ret, lo, hi = (row.get(k) for k in ("eval/return_per_step", "reward/true_random_per_step",
                                         "reward/true_expert_per_step"))
    if None in (ret, lo, hi) or abs(hi - lo) <= 1e-12:
        return None
    return (ret - lo) / (hi - lo)


def _learner_expert_progress(row: dict) -> tuple:
    """A row's learned reward per step of the learner and of the target expert, and the learner's
    true progress (:func:`reward_exploitation`'s keys; ``None`` where absent)."""
    return tuple(row.get(f"reward/{k}") for k in ("learner_per_step", "expert_per_step", "true_progress"))


def _pays_stalled_learner(row: dict) -> bool:
    """Whether one epoch's learner earns over :data:`RANDOM_SHARE` of the target expert's
    (positive) learned reward while its true progress is below :data:`COLLAPSE_PROGRESS`."""
    learner, expert, progress = _learner_expert_progress(row)
    return None not in (learner, expert, progress) and expert > 0 \
        and learner > max(RANDOM_SHARE * expert, REWARD_NEAR_ZERO) and progress < COLLAPSE_PROGRESS


def health_flags(row: dict, history: Sequence[dict]) -> list[str]:
    """Named problems of one epoch's diagnostics (``row``) given the epochs before it.

    Failures (see :data:`FAILURES`): a critic estimate or gradient penalty that is large and
    grew fast ("critic diverging"), most ``B^TL`` rewards at one end of their range ("reward
    saturated ..."), a constant reward, label nets that read differently in the reward's and
    the losses' BatchNorm mode while the losses still train ("label modes disagree"), a learner
    rewarded above the target expert while far below it in true reward
    (:func:`reward_exploitation`: "reward exploited"). Warnings: a gradient penalty far above its target ("critic unconstrained"), a
    reward uncorrelated with the true reward, random target behaviour (``B^TR`` rows) rewarded
    like the target expert's ("reward pays random behaviour"), a learner paid over half the target
    expert's learned reward on each of the last :data:`CRITIC_WINDOW` epochs while its true progress
    stayed near random ("reward pays a stalled learner": a milder exploit, e.g. a learner paid
    for holding one pose), a learner whose true progress
    fell from at least halfway to the target expert to near random within the last epochs
    ("learner collapsed": the policy side, e.g. a SAC collapse, when the reward stays
    correlated with the true reward; where evaluated, the evaluation of this epoch and the last
    must be near random too, :func:`eval_progress`).
    """
    flags = []
    # every critic estimate a method logs (DIFF-IL: frame and seq; D3IL: one per critic) and the GP
    critic_keys = [k for k in row if k.startswith("model/wasserstein_")] + ["model/gradient_penalty"]
    for key in critic_keys:
        v = row.get(key)
        if not isinstance(v, (int, float)):
            continue
        name = _CRITIC_NAMES.get(key, key[len("model/"):])
        past = [h.get(key) for h in history[-CRITIC_WINDOW:]]
        past = [abs(p) for p in past if p is not None]
        if len(past) >= CRITIC_WINDOW and abs(v) > CRITIC_LARGE and abs(v) > CRITIC_GROWTH * max(past[0], 1e-8):
            flags.append(f"critic diverging ({name} {past[0]:.3g} -> {v:.3g} in {CRITIC_WINDOW} epochs)")
    gp = row.get("model/gradient_penalty")
    if gp is not None and gp > GP_LIMIT:
        flags.append(f"critic unconstrained (GP {gp:.3g})")
    if row.get("reward/frac_near_zero", 0.0) > SATURATED_SHARE:
        flags.append(f"reward saturated at 0 ({row['reward/frac_near_zero']:.0%} of B^TL)")
    if row.get("reward/frac_near_max", 0.0) > SATURATED_SHARE:
        flags.append(f"reward saturated at -ln eps ({row['reward/frac_near_max']:.0%} of B^TL)")
    at_floor = row.get("reward/frac_near_min", 0.0) > SATURATED_SHARE
    if at_floor:
        flags.append(f"reward saturated at ln eps ({row['reward/frac_near_min']:.0%} of B^TL)")
    if row.get("reward/std") is not None and row["reward/std"] < 1e-6 and not row.get("reward/fixed"):
        flags.append("reward constant")
    gap = row.get("labels/max_mode_gap")
    # frozen models (diffil.freeze_after_epochs): no loss reads the training mode any more
    if gap is not None and gap > MODE_GAP_LIMIT and not row.get("diffil/frozen"):
        flags.append(f"label modes disagree (gap {gap:.2f})")
    learner, expert, progress = _learner_expert_progress(row)
    # above the expert by more than the "near 0" level: two rewards both ~0 are saturation, flagged
    # above, and so is a learner at a signed reward's floor (ln eps), where differences are noise
    if None not in (learner, expert, progress) and learner > expert + REWARD_NEAR_ZERO \
            and progress < EXPLOIT_PROGRESS and not at_floor:
        flags.append(f"reward exploited (learner {learner:.3g}/step vs target expert {expert:.3g}, "
                     f"at {progress:.0%} of the expert's true reward)")
    paid_random = row.get("reward/random_per_step")
    # a positive expert reward: over a share of it (and not ~0); one at or below 0 (a signed reward): above it
    if None not in (paid_random, expert) and (
            paid_random > max(RANDOM_SHARE * expert, REWARD_NEAR_ZERO) if expert > 0
            else paid_random > expert + REWARD_NEAR_ZERO):
        flags.append(f"reward pays random behaviour (B^TR {paid_random:.3g}/step vs target expert {expert:.3g})")
    recent = [*history[-(CRITIC_WINDOW - 1):], row]
    exploited = any(f.startswith("reward exploited") for f in flags)  # the stronger flag says it already
    if not exploited and len(recent) == CRITIC_WINDOW and all(_pays_stalled_learner(r) for r in recent):
        flags.append(f"reward pays a stalled learner (learner {learner:.3g}/step vs target expert {expert:.3g}, "
                     f"at most {max(r['reward/true_progress'] for r in recent):.0%} of the expert's true "
                     f"reward for {CRITIC_WINDOW} epochs)")
    best = [h.get("reward/true_progress") for h in history[-CRITIC_WINDOW:]]
    best = max((b for b in best if b is not None), default=None)
    # the policy too, where evaluated: this epoch's and the last one's evaluation near random (a
    # single failed exploration episode of a bimodal task, e.g. a missed swing-up, is no collapse)
    evaluated = [eval_progress(r) for r in (*history[-1:], row)]
    policy_fell = all(e < COLLAPSE_PROGRESS for e in evaluated if e is not None)
    if progress is not None and best is not None and best >= EXPLOIT_PROGRESS and progress < COLLAPSE_PROGRESS \
            and policy_fell:
        corr = row.get("reward/corr_true")
        reward_note = f"; learned reward r={corr:.2f} with the true reward" if corr is not None else ""
        flags.append(f"learner collapsed (true progress {best:.0%} -> {round(progress, 2) or 0.0:.0%} "
                     f"within {CRITIC_WINDOW} epochs{reward_note})")
    # undefined (None) when a reward is constant: a constant learned reward is flagged above, and a
    # constant true reward (ip's alive bonus) leaves nothing to correlate with
    corr = row.get("reward/corr_true")
    if corr is not None and corr < CORRELATION_MIN:
        flags.append(f"reward uncorrelated with the true reward (r={corr:.2f})")
    return flags


def is_failure(flag: str) -> bool:
    """Whether a flag of :func:`health_flags` is a failure (:data:`FAILURES`), not a warning."""
    return flag.startswith(FAILURES)


def health_summary(history: Sequence[dict], last: int = 20) -> dict:
    """How often each problem occurred over the run and over its ``last`` epochs, and whether
    those last epochs were free of failures (``healthy_last``)."""
    def count(rows):
        out: dict[str, int] = {}
        for r in rows:
            for f in r.get("health/flags", []):
                key = f.split(" (")[0]
                out[key] = out.get(key, 0) + 1
        return out

    tail = list(history[-last:])
    corr = [r["reward/corr_true"] for r in tail if r.get("reward/corr_true") is not None]
    return {
        "epochs": len(history), "last": len(tail), "flags_all": count(history), "flags_last": count(tail),
        "healthy_last": not any(is_failure(f) for r in tail for f in r.get("health/flags", [])),
        "corr_true_last_mean": sum(corr) / len(corr) if corr else None,
        "verdict_last_epoch": history[-1].get("health/verdict") if history else None,
    }
