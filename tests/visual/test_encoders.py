import numpy as np
import pytest

from frameskip.visual.encoders import (
    ENCODERS,
    DinoV2Encoder,
    PixelEncoder,
    make_encoder,
    parse_spec,
)


def test_pixel_encoder_block_averages():
    images = np.zeros((2, 32, 32, 3), dtype=np.uint8)
    images[0, :16, :16] = 255  # top-left quarter white
    feats = PixelEncoder(size=2).encode(images)
    assert feats.shape == (2, 2 * 2 * 3)
    np.testing.assert_allclose(feats[0].reshape(2, 2, 3)[:, :, 0], [[1, 0], [0, 0]])
    assert PixelEncoder().encode(np.zeros((1, 50, 70, 3), np.uint8)).shape == (1, 768)
    assert "model-free" in PixelEncoder().label


def test_parse_spec():
    assert parse_spec("dinov2") == ("dinov2", None)
    assert parse_spec("column:emb") == ("column", "emb")
    assert parse_spec("off") == parse_spec(None) == ("off", None)
    with pytest.raises(ValueError, match="unknown VAC encoder 'clip'; valid: dinov2, pixels"):
        parse_spec("clip")
    with pytest.raises(ValueError, match="needs the column name"):
        parse_spec("column:")
    assert ENCODERS.names() == ("dinov2", "pixels")
    assert isinstance(make_encoder("pixels"), PixelEncoder)
    with pytest.raises(ValueError, match="'column:emb' is not an image encoder"):
        make_encoder("column:emb")


def test_dinov2_from_a_local_directory_matches_the_model(tiny_dinov2):
    import torch
    import transformers

    enc = make_encoder("dinov2", model=str(tiny_dinov2), device="cpu")
    assert isinstance(enc, DinoV2Encoder) and enc.describe()["model"] == str(tiny_dinov2)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, size=(5, 40, 48, 3), dtype=np.uint8)
    feats = enc.encode(images)
    assert feats.shape == (5, 32) and feats.dtype == np.float32
    model = transformers.Dinov2Model.from_pretrained(tiny_dinov2).eval()
    processor = transformers.AutoImageProcessor.from_pretrained(tiny_dinov2)
    with torch.no_grad():
        ref = model(**processor(images=list(images), return_tensors="pt")).pooler_output.numpy()
    np.testing.assert_allclose(feats, ref, rtol=1e-4, atol=1e-5)
    one_by_one = np.concatenate([enc.encode(images[i : i + 1]) for i in range(5)])
    np.testing.assert_allclose(one_by_one, feats, rtol=1e-4, atol=1e-5)


def test_dinov2_without_weights_explains_what_to_do(tmp_path, monkeypatch):
    pytest.importorskip("transformers")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(ValueError, match="pass a local directory saved with save_pretrained"):
        DinoV2Encoder(str(tmp_path / "nothing-here"))
