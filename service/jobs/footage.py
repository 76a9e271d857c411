"""Frames to files: one image (PNG, JPEG, linear EXR), a PNG sequence in a folder, or a video.

Videos are encoded by the ffmpeg binary that the ``imageio-ffmpeg`` wheel ships (H.264 in ``.mp4``,
``.mkv`` and ``.mov``, VP9 in ``.webm``): nothing to install by hand. Every output appears whole or not
at all: a file through :func:`tiles.images.atomic_path`, a sequence in a ``.part`` folder renamed at
the end.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from terrashade.compute.render.frame import Frame
from terrashade.service import facts
from terrashade.tiles.errors import BadParameter
from terrashade.tiles.images import atomic_path, check_exposure, to_8bit, write_oiio

IMAGE_FORMATS = (".png", ".jpg", ".jpeg", ".exr")
FRAME_RE = re.compile(r"frame_\d{5}\.png")


def output_kind(path: Path, count: int) -> str:
    """``image``, ``video`` or ``sequence`` (a folder), refusing what cannot hold ``count`` frames."""
    ext = path.suffix.lower()
    if ext in IMAGE_FORMATS:
        if count != 1:
            raise BadParameter(f"{path}: an image holds one frame, not {count}; write a video "
                               f"({', '.join(facts.VIDEO_FORMATS)}) or a folder of PNG frames")
        return "image"
    if ext in facts.VIDEO_FORMATS:
        return "video"
    if ext:
        raise BadParameter(f"{path}: cannot write {ext!r}; use {', '.join(IMAGE_FORMATS + facts.VIDEO_FORMATS)} "
                           "or a folder")
    check_sequence_folder(path)
    return "sequence"


def pixels_8bit(f: Frame, exposure: float) -> np.ndarray:
    """``(H, W, 3)`` uint8 sRGB of a frame."""
    return np.ascontiguousarray(to_8bit(f.rgb, exposure)[:3].transpose(1, 2, 0))


def _image(path: Path, f: Frame, exposure: float) -> None:
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".exr":
            write_oiio(tmp, np.nan_to_num(f.rgb.astype(np.float32) * np.float32(2.0**exposure)), ["R", "G", "B"],
                       half=False)
        else:
            write_oiio(tmp, to_8bit(f.rgb, exposure)[:3], ["R", "G", "B"], half=False)


def _video(path: Path, frames: Iterable[Frame], fps: float, exposure: float) -> int:
    import imageio_ffmpeg

    n = 0
    with atomic_path(path) as tmp:
        writer = None
        try:
            for f in frames:
                img = pixels_8bit(f, exposure)
                if writer is None:
                    codec = "libvpx-vp9" if path.suffix.lower() == ".webm" else "libx264"
                    writer = imageio_ffmpeg.write_frames(tmp, (img.shape[1], img.shape[0]), fps=fps, codec=codec,
                                                         quality=8, macro_block_size=2, pix_fmt_out="yuv420p",
                                                         ffmpeg_log_level="error")
                    writer.send(None)
                writer.send(img)
                n += 1
        finally:
            if writer is not None:
                writer.close()
    return n


def check_sequence_folder(path: Path) -> None:
    """A sequence replaces only a folder of frames: another folder, or a file, is refused."""
    if path.exists() and (not path.is_dir() or any(not FRAME_RE.fullmatch(p.name) for p in path.iterdir())):
        raise BadParameter(f"{path}: exists and is not a folder of frame_NNNNN.png; name a new folder")


def _sequence(path: Path, frames: Iterable[Frame], exposure: float) -> int:
    check_sequence_folder(path)
    part = path.with_name(path.name + ".part")
    shutil.rmtree(part, ignore_errors=True)
    part.mkdir(parents=True)
    n = 0
    try:
        for f in frames:
            write_oiio(part / f"frame_{n:05d}.png", to_8bit(f.rgb, exposure)[:3], ["R", "G", "B"], half=False)
            n += 1
        old = path.with_name(path.name + ".old")
        if path.exists():
            shutil.rmtree(old, ignore_errors=True)
            path.rename(old)
        part.rename(path)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(part, ignore_errors=True)
        raise
    return n


def write_frames(path: Path, frames: Iterable[Frame], count: int, fps: float, exposure: float = 0.0) -> int:
    """Write the frames as the path asks (:func:`output_kind`); the number written."""
    check_exposure(exposure)
    kind = output_kind(path, count)
    if kind == "image":
        for f in frames:
            _image(path, f, exposure)
        return 1
    if kind == "video":
        return _video(path, frames, fps, exposure)
    return _sequence(path, frames, exposure)
