"""The one registry of methods a run can train: name, label for tables and figures, loss switches.

Every other place (config validation, reports, figures) reads this registry; adding a method
means adding one entry here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

__all__ = ["MethodSpec", "METHODS", "METHOD_NAMES", "method_label"]


@dataclass(frozen=True)
class MethodSpec:
    """One method.

    Attributes:
        name: the recipe's ``method=<name>``.
        label: how tables and figures name it (the paper's column or ablation label).
        loss_flags: keyword switches of :class:`~torchrl_diffil.objectives.DIFFILLoss` that
            make this method (empty for the full method).
    """

    name: str
    label: str
    loss_flags: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))


def _spec(name: str, label: str, **flags: bool) -> MethodSpec:
    return MethodSpec(name, label, MappingProxyType(flags))


#: DIFF-IL and the component ablations of the paper's §5.4 "Component Evaluation"
METHODS: MappingProxyType = MappingProxyType({s.name: s for s in (
    _spec("diffil", "DIFF-IL"),
    _spec("no_seq_wgan", "W/O WGAN (Seq.)", use_seq_wgan=False),
    _spec("no_frame_label", "W/O F_label,f", use_frame_label=False),
    _spec("seq_only", "Seq. Mapping Only", sequence_only=True),
)})

METHOD_NAMES: tuple[str, ...] = tuple(METHODS)


def method_label(name: str) -> str:
    """The label of a registered method; an unregistered name is shown as itself."""
    spec = METHODS.get(name)
    return spec.label if spec is not None else name
