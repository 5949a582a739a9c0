"""Frame encoders for VAC, chosen by name: ``dinov2``, ``pixels``, ``column:NAME``.

- ``dinov2``: a DINOv2 model through ``transformers`` (default ``facebook/dinov2-small``;
  any model id or a local directory saved with ``save_pretrained``), images prepared by
  the model's own image processor, the pooled CLS embedding as the feature; on ``cuda``
  when available (bf16), else the CPU (fp32).
- ``pixels``: a model-free encoder (frames downsampled to 16 x 16, RGB, in [0, 1]) for
  machines without weights. Labelled as such wherever results are reported.
- ``column:NAME``: per-frame embedding vectors already stored in the dataset (read with
  the actions; no decoding).
"""

from __future__ import annotations

import abc
from collections.abc import Callable

import numpy as np

from frameskip.extras import require
from frameskip.registry import Registry

DEFAULT_DINOV2 = "facebook/dinov2-small"
COLUMN_PREFIX = "column:"
OFF = ("off", "none")


class Encoder(abc.ABC):
    """Maps RGB frames (B, H, W, 3) uint8 to features (B, F) float32."""

    name: str
    label: str  # how results produced with it are described

    def prepare(self, images: np.ndarray) -> np.ndarray:
        """Per-frame preprocessing (runs in the decoding threads): (B, ...) arrays."""
        return images

    @abc.abstractmethod
    def encode_prepared(self, batch: np.ndarray) -> np.ndarray:
        """Features (B, F) float32 of a batch of :meth:`prepare` outputs."""

    def encode(self, images: np.ndarray) -> np.ndarray:
        """Features (B, F) float32 of RGB frames (B, H, W, 3) uint8."""
        return self.encode_prepared(self.prepare(images))

    def describe(self) -> dict:
        return {"encoder": self.name, "label": self.label}


EncoderFactory = Callable[..., Encoder]
"""``factory(model=None, device=None) -> Encoder``."""

ENCODERS: Registry[EncoderFactory] = Registry("VAC encoder", also=("column:NAME", "off"))
"""Image encoders by name. ``column:NAME`` (stored vectors) and ``off`` are not encoders."""


class PixelEncoder(Encoder):
    """Block-averaged 16 x 16 RGB thumbnails, flattened: no model, no weights."""

    name = "pixels"
    label = "pixels (model-free: 16x16 downsampled RGB)"

    def __init__(self, size: int = 16) -> None:
        self.size = size

    def encode_prepared(self, images: np.ndarray) -> np.ndarray:
        images = np.asarray(images, dtype=np.float32) / 255.0
        b, h, w, c = images.shape
        s = self.size
        ys = (np.arange(s + 1) * h) // s
        xs = (np.arange(s + 1) * w) // s
        rows = np.add.reduceat(images, ys[:-1], axis=1) / np.diff(ys)[None, :, None, None]
        cells = np.add.reduceat(rows, xs[:-1], axis=2) / np.diff(xs)[None, None, :, None]
        return cells.reshape(b, s * s * c)

    def describe(self) -> dict:
        return {**super().describe(), "size": self.size}


class DinoV2Encoder(Encoder):
    """A ``transformers`` DINOv2 model; features = pooled CLS embedding (B, hidden)."""

    name = "dinov2"

    def __init__(self, model: str | None = None, device: str | None = None, dtype=None) -> None:
        torch = require("torch", "vac", "the dinov2 VAC encoder")
        transformers = require("transformers", "vac", "the dinov2 VAC encoder")
        AutoImageProcessor, AutoModel = transformers.AutoImageProcessor, transformers.AutoModel

        self.model_id = model or DEFAULT_DINOV2
        try:
            self.processor = AutoImageProcessor.from_pretrained(self.model_id)
            self.model = AutoModel.from_pretrained(self.model_id)
        except OSError as err:
            raise ValueError(
                f"cannot load DINOv2 {self.model_id!r}: {err}. Without a model hub, pass a "
                "local directory saved with save_pretrained (--vac-model DIR), or use --vac pixels"
            ) from None
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        if dtype is None:
            dtype = torch.bfloat16 if self.device.type == "cuda" else torch.float32
        self.dtype = dtype
        self.model.to(self.device, dtype=dtype).eval()
        self.label = f"dinov2 ({self.model_id}, {self.device.type}, {str(dtype).split('.')[-1]})"

    def prepare(self, images: np.ndarray) -> np.ndarray:
        """The model's own image processor: (B, 3, S, S) float32."""
        return self.processor(images=list(images), return_tensors="np")["pixel_values"]

    def encode_prepared(self, batch: np.ndarray) -> np.ndarray:
        import torch

        pixels = torch.from_numpy(np.ascontiguousarray(batch)).to(self.device, dtype=self.dtype)
        with torch.inference_mode():
            out = self.model(pixel_values=pixels)
        pooled = (
            out.pooler_output
            if getattr(out, "pooler_output", None) is not None
            else (out.last_hidden_state[:, 0])
        )
        return pooled.float().cpu().numpy()

    def describe(self) -> dict:
        return {**super().describe(), "model": self.model_id, "device": self.device.type}


@ENCODERS.register("dinov2")
def _dinov2(model: str | None = None, device: str | None = None) -> Encoder:
    return DinoV2Encoder(model, device=device)


@ENCODERS.register("pixels")
def _pixels(model: str | None = None, device: str | None = None) -> Encoder:
    return PixelEncoder()  # model-free: the model and device do not apply


def parse_spec(spec: str | None) -> tuple[str, str | None]:
    """``"dinov2"`` -> (dinov2, None); ``"column:emb"`` -> (column, emb); off -> (off, None)."""
    if spec in (None, "", *OFF):
        return "off", None
    if spec.startswith(COLUMN_PREFIX):
        name = spec[len(COLUMN_PREFIX) :]
        if not name:
            raise ValueError("--vac column:NAME needs the column name")
        return "column", name
    return ENCODERS.check(spec), None


def make_encoder(spec: str, model: str | None = None, device: str | None = None) -> Encoder:
    """An image encoder by name (see :data:`ENCODERS`)."""
    kind, _ = parse_spec(spec)
    if kind not in ENCODERS:
        raise ValueError(f"{spec!r} is not an image encoder; valid: {', '.join(ENCODERS)}")
    return ENCODERS[kind](model=model, device=device)
