"""Encoding a tile's float bands in its format: images, packed client layouts, npy (no web code here)."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from terrashade.service import facts


class TileJob(Protocol):
    """What encoding reads of a tile job (:class:`service.jobs.tiles.TileJob`)."""

    product: str
    fmt: str | None
    exposure: float


def is_packed(product: str, fmt: str | None) -> bool:
    """Whether tiles of ``product`` in ``fmt`` are a packed client layout (:mod:`tiles.packed`)."""
    return facts.tile_product(product).packs(fmt)


def packed_layout(product: str, fmt: str | None, size: int, directions: int) -> dict | None:
    """The layout of packed client tiles (what their TileJSON or archive metadata carries), else None."""
    if not is_packed(product, fmt):
        return None
    from terrashade.tiles import packed

    return packed.layout(product, size, directions)


def encode(bands: np.ndarray, job: TileJob) -> tuple[str, bytes]:
    """``(media type, bytes)`` of a tile's bands in the job's format."""
    fmt = job.fmt
    assert fmt is not None  # (set by TileJob)
    from terrashade.tiles import images

    spec = facts.tile_product(job.product)
    if spec.packs(fmt):
        from terrashade.tiles import packed

        rgb = (packed.pack_transfer(bands[:16], bands[16:19]) if spec.packed == "transfer"
               else packed.pack_horizon(bands))
        return images.encode_image(rgb, fmt, ["R", "G", "B"])
    if fmt == "npy":
        from terrashade.tiles.store import array_to_bytes

        return "application/x-npy", array_to_bytes(bands.astype(np.float32))
    if spec.picture == "rgba" and fmt in ("png", "webp"):
        return images.encode_image(images.to_8bit(bands, job.exposure), fmt, ["R", "G", "B", "A"])
    if spec.picture == "rgba" and fmt == "jpg":  # lossy, no alpha: no data is black
        return images.encode_image(images.to_8bit(bands, job.exposure)[:3], "jpg", ["R", "G", "B"],
                                   attributes={"Compression": "jpeg:90"})
    if spec.picture == "grey" and fmt in ("png", "webp"):
        ok = np.isfinite(bands[0])
        grey = np.where(ok, np.round(np.clip(np.nan_to_num(bands[0]), 0.0, 1.0) * 255.0), 0).astype(np.uint8)
        return images.encode_image(np.stack([grey, np.where(ok, 255, 0).astype(np.uint8)]), fmt, ["Y", "A"])
    names = (images.transfer_channel_names() if spec.channels == "sh" else
             ["R", "G", "B"] if spec.channels == "rgb" else
             [job.product] if bands.shape[0] == 1 else [f"{job.product}{i:02d}" for i in range(bands.shape[0])])
    return images.encode_image(bands, fmt, names, half=fmt == "exr",
                               attributes={"terrashade:basis": images.SH_BASIS_NOTE} if bands.shape[0] == 16 else None)
