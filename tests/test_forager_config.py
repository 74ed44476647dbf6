"""ForagerConfig refuses a bad setting with a ValueError naming it, and round-trips."""

from __future__ import annotations

import pytest

from mlmdp_marl.agents import ForagerConfig
from mlmdp_marl.agents.config import NOVELTY_FORMS


@pytest.mark.parametrize(
    ("settings", "field"),
    [
        ({"novelty_form": "log"}, "novelty_form"),
        ({"novelty_form": None}, "novelty_form"),
        ({"count_scope": "team"}, "count_scope"),
        ({"hierarchy": "both"}, "hierarchy"),
        ({"novelty_sharpness": -1.0}, "novelty_sharpness"),
        ({"recompose_interval": 0}, "recompose_interval"),
        ({"passive_weight": 1.5}, "passive_weight"),
        ({"hold_instruction": 1}, "hold_instruction"),
    ],
)
def test_a_bad_setting_is_a_value_error_naming_it(settings, field):
    with pytest.raises(ValueError, match=field):
        ForagerConfig(**settings)


@pytest.mark.parametrize("form", NOVELTY_FORMS)
def test_every_novelty_form_round_trips_through_a_dict(form):
    config = ForagerConfig(novelty_form=form, novelty_sharpness=30.0)
    assert ForagerConfig.from_dict(config.to_dict()) == config
    assert config.to_dict()["novelty_form"] == form
    assert ForagerConfig().novelty_form == "relative"  # the default: counts / their mean


def test_the_tuned_baselines_keep_the_raw_counts_they_were_tuned_with():
    """The default form moved to relative counts; explore-tuned and the mixture form were tuned
    (and Fig. 3 measured) on raw counts and say so, while the hierarchical forager and its
    matched explorer take the default."""
    from mlmdp_marl.agents.config import split_settings
    from mlmdp_marl.experiments.fig4 import CONDITIONS

    def form(name):
        return split_settings(CONDITIONS[name]["config"])[1].novelty_form

    assert form("explore-tuned") == form("hier-mixture") == "count"
    assert form("hier-weights") == form("explore-matched") == ForagerConfig().novelty_form
    assert ForagerConfig().novelty_form == "relative"
