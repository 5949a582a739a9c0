"""The bench command line's configuration round trip."""

import pytest
from frameskip_metaworld.cli import _config_from_dict
from frameskip_metaworld.config import get_config


def test_saved_configuration_round_trips_and_new_settings_take_the_named_default():
    cfg = get_config("converged")
    assert _config_from_dict(cfg.to_dict(), get_config("default")) == cfg
    saved = cfg.to_dict()
    del saved["reading"]  # a bench.json written before the setting existed
    saved["eval"]["episodes"] = 7
    back = _config_from_dict(saved, cfg)
    assert back.reading is True and back.eval.episodes == 7
    assert _config_from_dict({"collect": {}}, cfg) is cfg  # unreadable: the fallback


def test_only_arms_keeps_exactly_the_named_arms_for_an_extension():
    import click
    from frameskip_metaworld.cli import configure
    from frameskip_metaworld.tradeoff import arm_label

    def arms_of(cfg):
        return sorted({arm_label(s.variant, s.ratio) for s in cfg.runs()})

    d4 = configure("idle", seeds=(8, 9), only_arms=("full-frame", "full@0.2", "idle-trim"))
    assert arms_of(d4) == ["full-frame", "full@0.2", "idle-trim"]  # not random@0.27
    assert {s.seed for s in d4.runs()} == {8, 9} and len(d4.runs()) == 6
    d1 = configure("tradeoff", seeds=(8,), only_arms=("coverage@0.05", "random@0.05"))
    assert arms_of(d1) == ["coverage@0.05", "random@0.05"] and d1.variants == ()
    with pytest.raises(click.UsageError, match=r"random@0\.3 is no arm.*random@0\.27"):
        configure("idle", only_arms=("random@0.3",))
