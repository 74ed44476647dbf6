"""ForagerConfig: how one hierarchical forager behaves (its own; foragers of a library may differ).

The library's settings (the model, subtask discovery, the refresh schedule) are
:class:`mlmdp_marl.online.OnlineConfig`; everything a forager decides for itself is here. The
defaults are the weights-form settings tuned on env seeds 100-102 of the 20-room task
(``docs/RESULTS.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = [
    "FORAGER_FIELDS",
    "LEGACY_FORAGER_SETTINGS",
    "NOVELTY_FORMS",
    "ForagerConfig",
    "split_settings",
]

NOVELTY_FORMS = ("count", "relative")
"""The values of ``ForagerConfig.novelty_form``."""


def _number(value: object) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float, np.number))


@dataclass(frozen=True)
class ForagerConfig:
    """Settings of a hierarchical forager's behaviour.

    Attributes:
        novelty_sharpness: beta_f of the base layer's copy weights (E22).
        higher_novelty_sharpness: beta_h of the copy weights at layers >= 1.
        instruction_sharpness: kappa of the weights form.
        passive_weight: alpha_p, the passive share of the weights-form behaviour.
        hierarchy: "weights" (the higher layer's desirability multiplies the lower copy
            weights), "mixture" (the paper's Eq. 2 with a third, hierarchical component) or
            "none".
        mixture_weights: (alpha_1, alpha_2, alpha_3) of Eq. 2 for the mixture form.
        instruction_scale: beta_r of the instruction (E17), mixture form.
        recompose_interval: own steps between recompositions of the forager's task (T_hl).
        count_scope: "agent" (its own visit counts) or "shared" (the library's, summed over
            its foragers).
        hold_instruction: weights form: keep the higher layers' instruction (their factor on
            the base copy weights) from one recomposition to the next until the forager is in
            the layer-1 state it points to (the argmax of u^1) or the library's model changes;
            the base layer's novelty is recomposed as always (an ablation: False, the default,
            recomputes the instruction at every recomposition).
        novelty_form: the counts the base layer's novelty (E22) reads: "relative" (the
            default, with ``novelty_sharpness`` 30: f / max(mean f, 1), counts in units of
            their mean over the modelled base states, fixed at each recomposition, a scale
            that does not grow with steps, so that late in a run the base layer's novelty does
            not outweigh the higher layers' instruction, docs/RESULTS.md) or "count" (raw
            visit counts f, the default before, tuned with ``novelty_sharpness`` 3: their
            spread grows with steps while the higher layers' terms keep their size,
            docs/issue14.md).
    """

    novelty_sharpness: float = 30.0
    higher_novelty_sharpness: float = 300.0
    instruction_sharpness: float = 20.0
    passive_weight: float = 0.0
    hierarchy: str = "weights"
    mixture_weights: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    instruction_scale: float = 10.0
    recompose_interval: int = 10
    count_scope: str = "agent"
    novelty_form: str = "relative"
    hold_instruction: bool = False

    def __post_init__(self) -> None:
        for name in (
            "novelty_sharpness",
            "higher_novelty_sharpness",
            "instruction_sharpness",
            "instruction_scale",
        ):
            value = getattr(self, name)
            if not _number(value) or not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0; got {value!r}")
        if not _number(self.passive_weight) or not 0 <= self.passive_weight <= 1:
            raise ValueError(f"passive_weight must lie in [0, 1]; got {self.passive_weight!r}")
        try:
            weights = np.asarray(self.mixture_weights, dtype=float)
        except (TypeError, ValueError):
            weights = np.zeros(0)
        if (
            weights.shape != (3,)
            or not np.all(np.isfinite(weights))
            or np.any(weights < 0)
            or weights.sum() <= 0
        ):
            raise ValueError(
                f"mixture_weights must be 3 non-negative numbers, not all 0; got "
                f"{self.mixture_weights!r}"
            )
        object.__setattr__(self, "mixture_weights", tuple(float(w) for w in weights))
        if self.hierarchy not in ("weights", "mixture", "none"):
            raise ValueError(
                f"hierarchy must be 'weights', 'mixture' or 'none'; got {self.hierarchy!r}"
            )
        interval = self.recompose_interval
        if (
            not _number(interval)
            or not np.isfinite(interval)
            or interval != int(interval)
            or interval < 1
        ):
            raise ValueError(f"recompose_interval must be an integer >= 1; got {interval!r}")
        object.__setattr__(self, "recompose_interval", int(interval))
        if self.count_scope not in ("agent", "shared"):
            raise ValueError(f"count_scope must be 'agent' or 'shared'; got {self.count_scope!r}")
        if not isinstance(self.hold_instruction, bool):
            raise ValueError(f"hold_instruction must be a bool; got {self.hold_instruction!r}")
        if self.novelty_form not in NOVELTY_FORMS:
            raise ValueError(
                f"novelty_form must be one of {NOVELTY_FORMS}; got {self.novelty_form!r}"
            )

    def to_dict(self) -> dict:
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in fields(self)
        }

    @classmethod
    def from_dict(cls, values: dict) -> ForagerConfig:
        unknown = set(values) - set(FORAGER_FIELDS)
        if unknown:
            raise ValueError(f"unknown ForagerConfig fields: {sorted(unknown)}")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in values.items()})


FORAGER_FIELDS = tuple(f.name for f in fields(ForagerConfig))
"""The names of a forager's settings."""


LEGACY_FORAGER_SETTINGS = {"novelty_form": "count"}
"""Forager settings added after a checkpoint schema, with the value in effect before they
existed (a saved forager config without ``novelty_form`` read raw counts)."""


def split_settings(settings: dict | None = None, *, legacy: bool = False):
    """A flat dict of settings as (OnlineConfig, ForagerConfig), each key to the config that
    has it. ``hierarchy="mixture"`` also sets the library's ``mixture_basis``. ``legacy``: the
    combined config of checkpoints of schema 2, where ``higher_interval`` was also the
    forager's ``recompose_interval``.

    Raises:
        ValueError: a key neither config has, or a value either config refuses.
    """
    from mlmdp_marl.online import OnlineConfig

    settings = dict(settings or {})
    library_fields = set(OnlineConfig.__dataclass_fields__)
    unknown = set(settings) - library_fields - set(FORAGER_FIELDS) - {"hierarchy"}
    if unknown:
        raise ValueError(
            f"unknown settings {sorted(unknown)}; known: library {sorted(library_fields)}, "
            f"forager {sorted(FORAGER_FIELDS)}"
        )
    library = {k: v for k, v in settings.items() if k in library_fields}
    forager = {k: v for k, v in settings.items() if k in FORAGER_FIELDS}
    if settings.get("hierarchy") == "mixture":
        library.setdefault("mixture_basis", True)
    if legacy and "higher_interval" in settings:
        forager.setdefault("recompose_interval", settings["higher_interval"])
    if legacy:
        forager = {**LEGACY_FORAGER_SETTINGS, **forager}
    return OnlineConfig(**library), ForagerConfig(**forager)
