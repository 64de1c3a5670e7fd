"""Frames of a segmented movie, from the files a user names on a command line.

:func:`read_frames` turns a list of sources (files, folders, glob patterns) into the 2-D frames
of the movie, in order, each with a name for error messages (``"movie.tif[page 3]"``,
``"frames/t010.png"``). What each library buys us:

- :mod:`tifffile` reads multi-page TIFF stacks (ImageJ and OME hyperstacks included) page by
  page into numpy, keeping 16- and 32-bit label images exact, and says (``series.axes``) which
  axis holds colour samples, so an RGB image is not mistaken for a 3-frame stack;
- :mod:`imageio` (``imageio.v3``, Pillow underneath) reads PNG without changing the dtype
  (16-bit label PNGs stay ``uint16``);
- numpy reads ``.npy`` arrays, and Cellpose's ``*_seg.npy`` files (a pickled dict whose
  ``"masks"`` entry is the label image). Pickles run code when loaded, so ``allow_pickle`` is
  used only for files named ``*_seg.npy``.

Sources
-------
Each source is one of

- a multi-page TIFF (``.tif``/``.tiff``): each page is a frame (every series in the file, in
  order; a series' first axis), named ``"movie.tif[page k]"`` (k from 0) when the file has more
  than one;
- a single-page TIFF or a PNG: one frame, named by its path (a palette PNG gives its palette
  indices, which are the labels, not the colours they stand for);
- a ``.npy`` array: 2-D is one frame, 3-D is frames along the first axis (``"a.npy[frame k]"``);
- a Cellpose ``*_seg.npy``: its ``"masks"`` entry, one frame;
- a folder: every ``*.tif``, ``*.tiff``, ``*.png`` and ``*.npy`` file in it (not in sub-folders),
  in natural order (:func:`natural_key`: ``t2`` before ``t10``);
- a glob pattern (``"movie/*.png"``): the matching files of those types, in natural order.

A path that exists is taken as a path even if it holds glob characters.

Frames are returned squeezed to 2-D, in their stored dtype (the caller checks for integer
labels), except that boolean images become ``uint8``. A colour image (last axis of length 3 or
4) is refused unless its three colour channels are equal (and the alpha channel, if any, is
constant); then one channel is taken.

Errors
------
Every error is a :class:`~vertexpulse.errors.TissueError` whose message starts with the file (and
the page or frame of a stack): a missing file, a pattern matching nothing, a folder without
images, an unreadable or corrupt file, an unsupported type, an image that is not 2-D, a colour
image, frames of different shapes.
"""

from __future__ import annotations

import glob
import logging
import re
import warnings
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import tifffile

from vertexpulse.errors import SceneWarning, TissueError

__all__ = ["read_frames", "expand_frames", "natural_key", "IMAGE_SUFFIXES"]

#: file types read from folders and glob patterns (lower case)
IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".npy")
#: suffix of Cellpose's segmentation files (pickled dicts)
SEG_SUFFIX = "_seg.npy"
_GLOB_CHARS = re.compile(r"[*?\[]")
_DIGITS = re.compile(r"(\d+)")


def natural_key(name) -> tuple:
    """Sort key putting ``frame2`` before ``frame10``: runs of digits compare as numbers, the
    rest case-insensitively; ties are broken by the name itself.

    Parameters
    ----------
    name : str or os.PathLike
        A file name or path.

    Returns
    -------
    tuple
        ``(parts, name)`` where ``parts`` alternates text (case-folded) and integers; keys of any
        two names compare without a type error.
    """
    text = str(name)
    parts = _DIGITS.split(text)
    return (tuple(int(p) if i % 2 else p.casefold() for i, p in enumerate(parts)), text)


def expand_frames(sources) -> list[str]:
    """The files named by ``sources``, in order (folders and patterns expanded, sorted)."""
    if isinstance(sources, (str, Path)):
        sources = [sources]
    files: list[str] = []
    for source in sources:
        text = str(source)
        path = Path(text)
        if path.is_dir():
            found = [str(path / p.name) for p in path.iterdir()
                     if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
            if not found:
                raise TissueError(f"{text}: folder holds no image files (expected "
                                  f"{', '.join('*' + s for s in IMAGE_SUFFIXES)})")
            files.extend(sorted(found, key=natural_key))
        elif path.exists():
            if not path.is_file():          # a FIFO or a device would block or never end
                raise TissueError(f"{text}: not a regular file (a FIFO, device or socket): "
                                  "give image files or a folder of them")
            files.append(text)
        elif _GLOB_CHARS.search(text):
            matches = glob.glob(text)
            found = [m for m in matches
                     if Path(m).is_file() and Path(m).suffix.lower() in IMAGE_SUFFIXES]
            if not found:
                what = "no files" if not matches else (
                    f"{len(matches)} paths, none of them a "
                    f"{'/'.join(IMAGE_SUFFIXES)} file")
                raise TissueError(f"{text}: pattern matches {what}")
            files.extend(sorted(found, key=natural_key))
        else:
            raise TissueError(f"{text}: no such file or folder")
    if not files:
        raise TissueError("no image files given")
    return files


def _single_channel(image: np.ndarray, name: str, colour: bool) -> np.ndarray:
    """Squeeze ``image`` to 2-D. With ``colour``, its last axis holds colour samples (grey +
    alpha, RGB or RGBA): equal colour channels and a constant alpha give one channel."""
    if colour:
        samples = image.shape[-1]
        if samples not in (1, 2, 3, 4):
            raise TissueError(f"{name}: image with {samples} colour samples per pixel (shape "
                              f"{image.shape}); a label image has one")
        n_colour = 3 if samples >= 3 else 1
        channels = image[..., :n_colour]
        grey = channels[..., 0]
        if not all(np.array_equal(grey, channels[..., k]) for k in range(1, n_colour)):
            raise TissueError(f"{name}: a colour (RGB) image, shape {image.shape}; label images "
                              f"must have one channel (save the label image itself, not a "
                              f"coloured rendering of it)")
        if samples in (2, 4):
            alpha = image[..., -1]
            if alpha.size and not np.all(alpha == alpha.flat[0]):
                raise TissueError(f"{name}: an image with a varying alpha (transparency) "
                                  f"channel, shape {image.shape}; label images must have one "
                                  f"channel")
        image = grey
    image = np.squeeze(image)
    if image.ndim != 2:
        raise TissueError(f"{name}: not a 2-D image: shape {image.shape} after removing axes "
                          f"of length 1")
    if min(image.shape) < 3:
        raise TissueError(f"{name}: an image of {image.shape[0]} x {image.shape[1]} pixels is "
                          "too small to hold a cell and its boundary")
    if image.dtype == bool:
        image = image.astype(np.uint8)
    return image


def _tiff_frames(data: np.ndarray, axes: str, path: str) -> list[tuple[np.ndarray, bool]]:
    """The frames of one TIFF series (each 2-D, or 3-D with colour samples last)."""
    colour = "S" in axes
    if colour:  # colour samples last, also for planar (separated) RGB
        data = np.moveaxis(data, axes.index("S"), -1)
    # axes of length 1 go, so that the frame axis is the first of what is left
    keep = [i for i, n in enumerate(data.shape) if n != 1 or (colour and i == data.ndim - 1)]
    data = data.reshape([data.shape[i] for i in keep])
    frame_ndim = 3 if colour else 2
    if data.ndim == frame_ndim:
        return [(data, colour)]
    if data.ndim == frame_ndim + 1:
        return [(frame, colour) for frame in data]
    raise TissueError(f"{path}: not a 2-D image or a stack of 2-D frames: shape {data.shape} "
                      f"(axes {axes!r})")


class _Records(logging.Handler):
    """Collects what a library logs (tifffile reports a corrupt page on its logger, which
    Python's last-resort handler would print as a stray line)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def _read_tiff(path: str) -> list[tuple[np.ndarray, str]]:
    frames: list[tuple[np.ndarray, bool]] = []
    log = logging.getLogger("tifffile")
    records = _Records()
    log.addHandler(records)
    propagate, log.propagate = log.propagate, False
    try:
        with tifffile.TiffFile(path) as tif:
            # pages written one by one form one series each: read every series, in order
            for series in tif.series:
                frames.extend(_tiff_frames(series.asarray(), series.axes, path))
    except TissueError:
        raise
    except Exception as exc:  # tifffile raises many kinds on corrupt files
        said = f" (tifffile: {records.messages[0]})" if records.messages else ""
        raise TissueError(f"{path}: cannot be read as a TIFF image: {exc}{said}") from exc
    finally:
        log.removeHandler(records)
        log.propagate = propagate
    if not frames:
        raise TissueError(f"{path}: TIFF file without images")
    if records.messages:
        warnings.warn(f"{path}: tifffile: {records.messages[0]}"
                      + (f" (and {len(records.messages) - 1} more)"
                         if len(records.messages) > 1 else ""), SceneWarning, stacklevel=3)
    if len(frames) == 1:
        return [(_single_channel(frames[0][0], path, frames[0][1]), path)]
    out = []
    for k, (frame, colour) in enumerate(frames):
        name = f"{path}[page {k}]"
        out.append((_single_channel(frame, name, colour), name))
    return out


def _read_png(path: str) -> list[tuple[np.ndarray, str]]:
    try:
        # a palette ("P") PNG stores the labels as palette indices: read those, not colours
        palette = iio.immeta(path, plugin="pillow").get("mode") == "P"
        image = np.asarray(iio.imread(path, plugin="pillow", mode="P") if palette
                           else iio.imread(path, plugin="pillow"))
    except Exception as exc:  # Pillow and imageio raise many kinds on corrupt files
        raise TissueError(f"{path}: cannot be read as a PNG image: {exc}") from exc
    return [(_single_channel(image, path, image.ndim == 3), path)]


def _check_npy_magic(path: str, what: str) -> None:
    """Refuse a file that does not start as a .npy file does (before numpy sees it: np.load
    would otherwise take it for a raw pickle)."""
    try:
        with open(path, "rb") as stream:
            magic = stream.read(6)
    except OSError as exc:
        raise TissueError(f"{path}: cannot be read: {exc}") from exc
    if magic != b"\x93NUMPY":
        raise TissueError(f"{path}: cannot be read as {what}: not a .npy file (it does not "
                          f"start with the .npy magic bytes)")


def _read_seg(path: str) -> list[tuple[np.ndarray, str]]:
    _check_npy_magic(path, "a Cellpose _seg.npy file")
    try:
        content = np.load(path, allow_pickle=True)
        if isinstance(content, np.ndarray) and content.dtype == object and content.ndim == 0:
            content = content.item()
    except Exception as exc:  # unpickling can raise anything
        raise TissueError(f"{path}: cannot be read as a Cellpose _seg.npy file: {exc}") from exc
    if not isinstance(content, dict):
        raise TissueError(f"{path}: not a Cellpose _seg.npy file: holds a "
                          f"{type(content).__name__}, not a dict with a 'masks' entry")
    if "masks" not in content:
        raise TissueError(f"{path}: Cellpose _seg.npy file without a 'masks' entry (keys: "
                          f"{', '.join(map(str, content))})")
    name = path
    masks = np.asarray(content["masks"])
    if masks.dtype == object:
        raise TissueError(f"{name}: the 'masks' entry is not a numeric array")
    return [(_single_channel(masks, name, False), name)]


def _read_npy(path: str) -> list[tuple[np.ndarray, str]]:
    _check_npy_magic(path, "a .npy array")
    try:
        data = np.load(path, allow_pickle=False)
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise TissueError(f"{path}: holds Python objects; only Cellpose files named "
                              f"*{SEG_SUFFIX} are loaded with pickle") from exc
        raise TissueError(f"{path}: cannot be read as a .npy array: {exc}") from exc
    except Exception as exc:
        raise TissueError(f"{path}: cannot be read as a .npy array: {exc}") from exc
    if not isinstance(data, np.ndarray):  # an .npz archive saved under a .npy name
        raise TissueError(f"{path}: not a single .npy array")
    data = np.squeeze(data) if data.ndim > 3 else data
    if data.ndim == 2:
        return [(_single_channel(data, path, False), path)]
    if data.ndim == 3:
        out = []
        for k in range(data.shape[0]):
            name = f"{path}[frame {k}]"
            out.append((_single_channel(data[k], name, False), name))
        return out
    raise TissueError(f"{path}: not a 2-D image or a stack of 2-D frames: shape {data.shape}")


def _read_file(path: str) -> list[tuple[np.ndarray, str]]:
    lower = path.lower()
    suffix = Path(lower).suffix
    if suffix in (".tif", ".tiff"):
        return _read_tiff(path)
    if suffix == ".png":
        return _read_png(path)
    if lower.endswith(SEG_SUFFIX):
        return _read_seg(path)
    if suffix == ".npy":
        return _read_npy(path)
    raise TissueError(f"{path}: unsupported image type {Path(path).suffix or '(no suffix)'!r} "
                      f"(expected {', '.join(IMAGE_SUFFIXES)})")


def read_frames(sources) -> tuple[list[np.ndarray], list[str]]:
    """Read the frames of a segmented movie from files, folders and glob patterns.

    Parameters
    ----------
    sources : sequence of str or os.PathLike, or one of them
        Files (TIFF stacks or single images, PNG, ``.npy``, Cellpose ``*_seg.npy``), folders
        and glob patterns, as typed on a command line (see the module docstring).

    Returns
    -------
    frames : list of ndarray, each shape (H, W)
        The F frames in order, in their stored dtype (``bool`` becomes ``uint8``); every frame
        has the shape of the first one.
    names : list of str, length F
        Each frame's name for messages: the file, with ``[page k]`` (TIFF) or ``[frame k]``
        (``.npy``) for a frame of a stack.

    Raises
    ------
    TissueError
        A source is missing, a pattern matches nothing, a folder has no images, a file is
        unreadable, of an unsupported type, not 2-D, a colour image, or frames differ in shape;
        the message starts with the file (and page).
    """
    frames: list[np.ndarray] = []
    names: list[str] = []
    for path in expand_frames(sources):
        for image, name in _read_file(path):
            if frames and image.shape != frames[0].shape:
                raise TissueError(
                    f"{name}: frame {len(frames)} is {image.shape[0]}x{image.shape[1]}, the "
                    f"first frame ({names[0]}) is {frames[0].shape[0]}x{frames[0].shape[1]}")
            frames.append(image)
            names.append(name)
    return frames, names
