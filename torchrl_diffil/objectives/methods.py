"""The one registry of methods a run can train: name, label for tables and figures, which
learner runs it, loss switches.

Every other place (config validation, the trainer's learner factory, reports, figures) reads
this registry; adding a method means adding one entry here and, for a new ``learner``, one
factory in :mod:`torchrl_diffil.trainers.learners`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

__all__ = ["MethodSpec", "METHODS", "METHOD_NAMES", "BASELINE_NAMES", "method_label"]


@dataclass(frozen=True)
class MethodSpec:
    """One method.

    Attributes:
        name: the recipe's ``method=<name>``.
        label: how tables and figures name it (the paper's column or ablation label).
        learner: which learner family trains it (``diffil`` for DIFF-IL and its ablations, the
            method's own name for a comparison method).
        loss_flags: keyword switches of :class:`~torchrl_diffil.objectives.DIFFILLoss` that
            make this method (empty for the full method and for the comparison methods).
        paper_column: the column of the paper's Table 1 that reports it (``None``: not in Table 1).
        from_pixels: whether its models see the rendered frames (``False``: GWIL and the two SAC
            reference lines learn from true states only, so their results do not depend on how an env renders).
    """

    name: str
    label: str
    learner: str = "diffil"
    loss_flags: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    paper_column: str | None = None
    from_pixels: bool = True


def _spec(name: str, label: str, learner: str = "diffil", paper_column: str | None = None, from_pixels: bool = True,
          **flags: bool) -> MethodSpec:
    return MethodSpec(name, label, learner, MappingProxyType(flags), paper_column, from_pixels)


#: DIFF-IL, the component ablations of the paper's §5.4 "Component Evaluation", the
#: comparison methods of Table 1 (paper Appendix "Other Cross-Domain IL Methods") and SAC on
#: the true target reward (the oracle line) and on a constant reward (the survival-bias control)
METHODS: MappingProxyType = MappingProxyType({s.name: s for s in (
    _spec("diffil", "DIFF-IL", paper_column="DIFF-IL"),
    _spec("no_seq_wgan", "W/O WGAN (Seq.)", use_seq_wgan=False),
    _spec("no_frame_label", "W/O F_label,f", use_frame_label=False),
    _spec("seq_only", "Seq. Mapping Only", sequence_only=True),
    # in Table 1's column order
    _spec("d3il", "D3IL", "d3il", paper_column="D3IL"),
    _spec("degail", "DeGAIL", "degail", paper_column="DeGAIL"),
    _spec("gwil", "GWIL", "gwil", paper_column="GWIL", from_pixels=False),
    _spec("tpil", "TPIL", "tpil", paper_column="TPIL"),
    _spec("oracle_sac", "SAC (true reward)", "oracle_sac", from_pixels=False),
    _spec("constant_reward", "SAC (constant reward)", "constant_reward", from_pixels=False),
)})

METHOD_NAMES: tuple[str, ...] = tuple(METHODS)

#: the comparison methods (everything that is not DIFF-IL or one of its ablations)
BASELINE_NAMES: tuple[str, ...] = tuple(n for n, s in METHODS.items() if s.learner != "diffil")


def method_label(name: str) -> str:
    """The label of a registered method; an unregistered name is shown as itself."""
    spec = METHODS.get(name)
    return spec.label if spec is not None else name
