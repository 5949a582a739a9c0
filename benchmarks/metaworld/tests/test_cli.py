"""The bench command line's configuration round trip."""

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
