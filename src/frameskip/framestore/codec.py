"""How a store keeps its frames: ``raw`` (uint8 arrays as decoded), ``png`` (exact) or
``jpeg`` (lossy, ``quality`` 1-100), encoded and decoded with ``imagecodecs``
(libjpeg-turbo for JPEG, libspng for PNG: the fastest decoders measured for this use).

Frames travel as LeRobot returns them, (C, H, W) uint8 with C = 1 or 3 (PNG: 1 to 4);
encoded images are (H, W, C) as the formats store them. Decoding writes into a given
(H, W, C) view, so a batch of frames is decoded without one allocation per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CODECS = ("raw", "jpeg", "png")
DEFAULT_QUALITY = 90  # JPEG


class CodecError(ValueError):
    """A codec was asked for something it cannot do (unknown name, bad quality, shape)."""


@dataclass(frozen=True)
class Codec:
    """One codec setting: ``name`` in :data:`CODECS` and, for JPEG, ``quality`` (1-100).

    ``record()`` is what a store's manifest and fingerprint hold; ``library`` the version
    of the library that encodes and decodes (recorded, not compared).
    """

    name: str = "raw"
    quality: int | None = None

    @classmethod
    def of(cls, name: str = "raw", quality: int | None = None) -> Codec:
        """A validated codec: quality defaults to 90 for JPEG and must be None otherwise."""
        if name not in CODECS:
            raise CodecError(f"unknown frame codec {name!r} (known: {', '.join(CODECS)})")
        if name != "jpeg":
            if quality is not None:
                raise CodecError(f"--quality applies to the jpeg codec only, not {name!r}")
            return cls(name, None)
        quality = DEFAULT_QUALITY if quality is None else quality
        if isinstance(quality, bool) or not isinstance(quality, (int, np.integer)):
            raise CodecError(f"JPEG quality must be an integer in [1, 100], got {quality!r}")
        if not 1 <= int(quality) <= 100:
            raise CodecError(f"JPEG quality must be in [1, 100], got {quality}")
        return cls(name, int(quality))

    @classmethod
    def from_record(cls, record) -> Codec:
        """The codec of a manifest's ``codec`` record (CodecError if it is not one)."""
        if not isinstance(record, dict) or not isinstance(record.get("name"), str):
            raise CodecError(f"not a codec record: {record!r}")
        return cls.of(record["name"], record.get("quality"))

    @property
    def encoded(self) -> bool:
        """Whether frames are stored as variable-length encoded images (not raw arrays)."""
        return self.name != "raw"

    @property
    def exact(self) -> bool:
        return self.name != "jpeg"

    @property
    def label(self) -> str:
        """``raw``, ``png`` or ``jpeg-q90``: in default store paths and summaries."""
        return f"jpeg-q{self.quality}" if self.name == "jpeg" else self.name

    def record(self) -> dict:
        return {"name": self.name, "quality": self.quality}

    def library(self) -> str | None:
        """``imagecodecs <version>`` for encoded codecs (None for raw)."""
        if not self.encoded:
            return None
        return f"imagecodecs {_imagecodecs().__version__}"

    def check_shape(self, shape) -> None:
        """CodecError unless frames of (C, H, W) ``shape`` can be stored with this codec."""
        channels = int(shape[0])
        allowed = {"raw": range(1, 1 << 16), "jpeg": (1, 3), "png": (1, 2, 3, 4)}[self.name]
        if channels not in allowed:
            raise CodecError(
                f"the {self.name} codec stores frames of {tuple(allowed)[:4]} channels, "
                f"not {channels} (frames of {list(shape)}); use --codec raw"
            )

    def encode(self, frame: np.ndarray) -> bytes:
        """One (C, H, W) uint8 frame -> the encoded image's bytes."""
        codecs = _imagecodecs()
        image = _hwc(frame)
        if self.name == "jpeg":
            return bytes(codecs.jpeg8_encode(image, level=self.quality, subsampling="420"))
        if self.name == "png":
            return bytes(codecs.spng_encode(image))
        raise CodecError("raw frames are not encoded")

    def decode_into(self, data, out: np.ndarray) -> None:
        """Decode one encoded image into ``out``: a C-contiguous (H, W, C) uint8 array, or
        (H, W) for one channel. Raises ValueError when ``data`` holds an image of another
        shape, the library's own error (a RuntimeError) when it cannot be decoded."""
        codecs = _imagecodecs()
        decode = codecs.jpeg8_decode if self.name == "jpeg" else codecs.spng_decode
        decoded = decode(data, out=out)
        if decoded is not out:  # not expected from imagecodecs; never return other memory
            raise ValueError("the decoder did not write into the given frame buffer")


def _hwc(frame: np.ndarray) -> np.ndarray:
    """(C, H, W) -> contiguous (H, W) for one channel, else (H, W, C)."""
    frame = np.asarray(frame)
    if frame.dtype != np.uint8 or frame.ndim != 3:
        raise CodecError(f"frames are (C, H, W) uint8, got {frame.dtype}{list(frame.shape)}")
    if frame.shape[0] == 1:
        return np.ascontiguousarray(frame[0])
    return np.ascontiguousarray(frame.transpose(1, 2, 0))


def _imagecodecs():
    try:
        import imagecodecs
    except ImportError:  # pragma: no cover - the lerobot extra installs it
        raise CodecError(
            "the jpeg and png frame codecs need imagecodecs: pip install 'frameskip[lerobot]' "
            "(or pip install imagecodecs)"
        ) from None
    return imagecodecs


class ErrorStats:
    """Running error of stored frames against the frames they were made from (uint8 levels):
    mean absolute error, PSNR over all pixels (from the mean squared error), the worst
    frame's PSNR and the largest absolute error. Additive across blocks and ranks."""

    def __init__(self) -> None:
        self.pixels = 0
        self.abs_sum = 0.0
        self.sq_sum = 0.0
        self.max_abs = 0
        self.min_frame_psnr = float("inf")

    def add(self, stored: np.ndarray, reference: np.ndarray) -> None:
        """Add a block of (S, C, H, W) uint8 frames."""
        diff = stored.astype(np.int16) - reference.astype(np.int16)
        if diff.size == 0:
            return
        absolute = np.abs(diff)
        squares = (diff.astype(np.int32) ** 2).reshape(diff.shape[0], -1)
        per_frame = squares.mean(axis=1)
        self.pixels += int(diff.size)
        self.abs_sum += float(absolute.sum(dtype=np.int64))
        self.sq_sum += float(squares.sum(dtype=np.int64))
        self.max_abs = max(self.max_abs, int(absolute.max()))
        self.min_frame_psnr = min(self.min_frame_psnr, _psnr(float(per_frame.max())))

    def merge(self, other: ErrorStats) -> None:
        self.pixels += other.pixels
        self.abs_sum += other.abs_sum
        self.sq_sum += other.sq_sum
        self.max_abs = max(self.max_abs, other.max_abs)
        self.min_frame_psnr = min(self.min_frame_psnr, other.min_frame_psnr)

    def record(self) -> dict:
        """``{"mae", "psnr_db", "min_frame_psnr_db", "max_abs_error", "pixels"}``; PSNRs of
        identical frames are ``None`` (infinite; JSON has no infinity)."""
        mse = self.sq_sum / max(self.pixels, 1)
        psnr, worst = _psnr(mse), self.min_frame_psnr
        return {
            "mae": self.abs_sum / max(self.pixels, 1),
            "psnr_db": None if psnr == float("inf") else round(psnr, 3),
            "min_frame_psnr_db": None if worst == float("inf") else round(worst, 3),
            "max_abs_error": self.max_abs,
            "pixels": self.pixels,
        }


def _psnr(mse: float) -> float:
    return float("inf") if mse <= 0 else float(10.0 * np.log10(255.0**2 / mse))


def describe_error(record: dict) -> str:
    """``MAE 1.54, PSNR 41.2 dB (worst frame 37.9 dB)``, or ``exact`` for zero error."""
    if not record.get("max_abs_error"):
        return "exact"
    worst = record.get("min_frame_psnr_db")
    return (
        f"MAE {record['mae']:.2f}, PSNR {record['psnr_db']:.1f} dB"
        + (f" (worst frame {worst:.1f} dB)" if worst is not None else "")
        + f", max error {record['max_abs_error']}"
    )
